# The mesh in containers, secure profile: one router, every service a client of it over TLS with
# mutual certificates, its own password and the router's access control. Nothing here runs
# without credentials: make them first, naming the router's container host,
#   make certs HOSTS=router            (add this host's address too if services elsewhere join)
#   docker compose -f deploy/compose.yaml up --build
# Each container mounts only its own credentials (read-only) from deploy/certs/out/, and the
# services that serve trained files mount ../data. The router's port is published on this
# host's loopback only; set LMDPGN_ROUTER_ADDR to this host's address to let other hosts in
# (their services connect to tls/ADDR:7447; the router's certificate must name ADDR).
# Run a service on its own with the same image:
#   docker run --rm -e LMDPGN_SECURE=/certs -v $PWD/deploy/certs/out/ca.pem:/certs/ca.pem:ro \
#     -v $PWD/deploy/certs/out/sim.pem:/certs/sim.pem:ro -v $PWD/deploy/certs/out/sim.key:/certs/sim.key:ro \
#     -v $PWD/deploy/certs/out/sim.password:/certs/sim.password:ro lmdpgn \
#     lmdpgn serve sim --workspace apartment --connect tls/ROUTER_ADDR:7447

x-image: &image
  image: lmdpgn:0.1.0
  restart: unless-stopped

services:
  router:
    <<: *image
    build: { context: .., dockerfile: deploy/Dockerfile }
    command: ["lmdpgn", "router", "--listen", "tls/0.0.0.0:7447"]  # inside its container: the compose network
    environment: { LMDPGN_SECURE: /certs }
    ports: ["${LMDPGN_ROUTER_ADDR:-127.0.0.1}:7447:7447"]
    volumes:
      - ./certs/out/ca.pem:/certs/ca.pem:ro
      - ./certs/out/router.pem:/certs/router.pem:ro
      - ./certs/out/router.key:/certs/router.key:ro
      - ./certs/out/users.txt:/certs/users.txt:ro

  sim:
    <<: *image
    command: ["lmdpgn", "serve", "sim", "--workspace", "apartment", "office", "house", "--connect", "tls/router:7447"]
    environment: { LMDPGN_SECURE: /certs }
    depends_on: [router]
    volumes:
      - ./certs/out/ca.pem:/certs/ca.pem:ro
      - ./certs/out/sim.pem:/certs/sim.pem:ro
      - ./certs/out/sim.key:/certs/sim.key:ro
      - ./certs/out/sim.password:/certs/sim.password:ro

  oracle:
    <<: *image
    command: ["lmdpgn", "serve", "oracle", "--connect", "tls/router:7447"]
    environment: { LMDPGN_SECURE: /certs }
    depends_on: [router]
    volumes:
      - ./certs/out/ca.pem:/certs/ca.pem:ro
      - ./certs/out/oracle.pem:/certs/oracle.pem:ro
      - ./certs/out/oracle.key:/certs/oracle.key:ro
      - ./certs/out/oracle.password:/certs/oracle.password:ro

  embedding:
    <<: *image
    command: ["lmdpgn", "serve", "embedding", "--data-dir", "/data", "--connect", "tls/router:7447"]
    environment: { LMDPGN_SECURE: /certs }
    depends_on: [router]
    volumes:
      - ../data:/data:ro
      - ./certs/out/ca.pem:/certs/ca.pem:ro
      - ./certs/out/embedding.pem:/certs/embedding.pem:ro
      - ./certs/out/embedding.key:/certs/embedding.key:ro
      - ./certs/out/embedding.password:/certs/embedding.password:ro

  teacher:
    <<: *image
    command: ["lmdpgn", "serve", "teacher", "--data-dir", "/data", "--connect", "tls/router:7447"]
    environment: { LMDPGN_SECURE: /certs }
    depends_on: [router]
    volumes:
      - ../data:/data:ro
      - ./certs/out/ca.pem:/certs/ca.pem:ro
      - ./certs/out/teacher.pem:/certs/teacher.pem:ro
      - ./certs/out/teacher.key:/certs/teacher.key:ro
      - ./certs/out/teacher.password:/certs/teacher.password:ro

  distill:
    <<: *image
    command: ["lmdpgn", "serve", "distill", "--data-dir", "/data", "--connect", "tls/router:7447"]
    environment: { LMDPGN_SECURE: /certs }
    depends_on: [router]
    volumes:
      - ../data:/data:ro
      - ./certs/out/ca.pem:/certs/ca.pem:ro
      - ./certs/out/distill.pem:/certs/distill.pem:ro
      - ./certs/out/distill.key:/certs/distill.key:ro
      - ./certs/out/distill.password:/certs/distill.password:ro

  student:
    <<: *image
    command: ["lmdpgn", "serve", "student", "--name", "mlp", "--data-dir", "/data", "--connect", "tls/router:7447"]
    environment: { LMDPGN_SECURE: /certs }
    depends_on: [router]
    volumes:
      - ../data:/data:ro
      - ./certs/out/ca.pem:/certs/ca.pem:ro
      - ./certs/out/student-mlp.pem:/certs/student-mlp.pem:ro
      - ./certs/out/student-mlp.key:/certs/student-mlp.key:ro
      - ./certs/out/student-mlp.password:/certs/student-mlp.password:ro

  evaluate:
    <<: *image
    command: ["lmdpgn", "serve", "evaluate", "--data-dir", "/data", "--connect", "tls/router:7447"]
    environment: { LMDPGN_SECURE: /certs }
    depends_on: [router]
    volumes:
      - ../data:/data  # it writes its pictures under data/eval/
      - ./certs/out/ca.pem:/certs/ca.pem:ro
      - ./certs/out/evaluate.pem:/certs/evaluate.pem:ro
      - ./certs/out/evaluate.key:/certs/evaluate.key:ro
      - ./certs/out/evaluate.password:/certs/evaluate.password:ro
