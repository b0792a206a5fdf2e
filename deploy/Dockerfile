# The image of deploy/compose.yaml: this repository installed, CPU torch. Build from the
# repository root: docker build -f deploy/Dockerfile -t lmdpgn:0.1.0 .
FROM python:3.11-slim
RUN apt-get update && apt-get install -y --no-install-recommends libgl1 libglib2.0-0 && rm -rf /var/lib/apt/lists/*
WORKDIR /app
COPY pyproject.toml ./
COPY protocol ./protocol
COPY services ./services
RUN pip install --no-cache-dir torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu \
    && pip install --no-cache-dir .
# No credentials in the image: each container mounts its own under /certs (LMDPGN_SECURE=/certs).
# The keys are mode 600: run the container as their owner (compose `user:`) if that is not root.
CMD ["lmdpgn", "--help"]
