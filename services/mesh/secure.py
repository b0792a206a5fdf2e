"""The secure profile: who may do what on the mesh, and the Zenoh configuration that enforces it.

Three locks, all checked by the router (services are ``client``s, so that every message crosses it,
docs/design.md §10):

- TLS with mutual certificates: the router and every process hold a certificate of the mesh's
  private CA (``make certs``, deploy/certs/make_certs.sh); a client without one, or with one of
  another CA, is refused during the handshake.
- user/password: each process presents its principal's name and password (``NAME.password``);
  the router checks them against its dictionary (``users.txt``).
- an access-control list with ``default_permission: deny``: each principal may do only its part.

A principal is a service of services/mesh/table.py by its name (``sim``, ``oracle``, ``embedding``,
``teacher``, ``distill``, ``evaluate``), a student by ``student-{name}``, and ``operator`` for a
person's tools (``lmdpgn status``, ``eval``, ``ranks``), which may ask anything and declare nothing.
Its ACL subject is its user name *and* its certificate's common name, both required, so that the
subjects are disjoint (a connection matching several would be allowed if any allowed). What each
principal serves, publishes and announces comes from the table and from the endpoints of
protocol/keys.py (a service owns the endpoints under its key segment); what it asks is listed in
``ASKS`` below, from the calls each service and its jobs make. This module imports no Zenoh: it
builds plain dictionaries that services/mesh/config.py inserts into a ``zenoh.Config`` and that
``python -m services.mesh.secure write`` renders into deploy/zenoh/secure/.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path

from protocol import keys
from protocol.keys import Endpoint
from services.mesh import table

OPERATOR = "operator"
"""a person's tools: ask every endpoint, subscribe to every publication, declare nothing"""
ROUTER = "router"
"""the router's server certificate (it is no ACL subject: the ACL is the router's own)"""
STUDENT_PREFIX = "student-"
DEFAULT_STUDENTS = ("mlp",)
"""the students ``make certs`` makes credentials for unless told (STUDENTS=...)"""
DEFAULT_DIR = "deploy/certs/out"
"""where ``make certs`` writes the credentials (git-ignored)"""
DEFAULT_PORT = 7447
TLS_DEFAULT_ENDPOINT = f"tls/127.0.0.1:{DEFAULT_PORT}"

SIM_REPLICAS = (keys.SIM_AT_INFO, keys.SIM_AT_RESET, keys.SIM_AT_STEP)
"""what a client that spreads episodes over simulator replicas asks (services/mesh/replicas.py)"""
ASKS: dict[str, tuple[Endpoint, ...]] = {
    "sim": (),
    "oracle": (keys.SIM_INFO,),  # it learns each workspace from the simulator
    "embedding": (keys.SIM_INFO, keys.SIM_RENDER),  # `lmdpgn train embedding` renders its data sets
    "teacher": (keys.EMBED_FPV,  # the service embeds images; `lmdpgn train teacher` also rolls out episodes
                keys.SIM_INFO, keys.SIM_RESET, keys.SIM_STEP, keys.ORACLE_REWARD,  # (`lmdpgn ranks` is the operator's)
                *SIM_REPLICAS),
    "distill": (keys.SIM_INFO, keys.SIM_RESET, keys.SIM_STEP, keys.TEACHER_RANKS, keys.EMBED_LMD, *SIM_REPLICAS),  # `lmdpgn distill`
    "student": (keys.EMBED_FPV, keys.EMBED_LMD, keys.TEACHER_RANKS, keys.EVAL_SCORE, keys.KD_DATASET),
    "evaluate": (keys.SIM_INFO, keys.SIM_RESET, keys.SIM_STEP, keys.SIM_RENDER, keys.ORACLE_DISTANCE,
                 keys.ORACLE_BEST_ACTION, keys.TEACHER_ACT, keys.STUDENT_ACT, *SIM_REPLICAS),
}  # fmt: skip
"""the query endpoints each service (and the jobs run under its principal) calls, any workspace"""
SUBSCRIBES: dict[str, tuple[Endpoint, ...]] = {"student": (keys.KD_SAMPLES,)}
"""the publications each service may read (a student reads distillation samples)"""


class SecureConfigError(ValueError):
    """The secure profile cannot be set up as asked: one sentence naming what to do."""


@dataclass(frozen=True)
class Grants:
    """What one principal may do, as key expressions with the prefix (wildcards for parameters)."""

    serve: tuple[str, ...] = ()
    """queryables it declares: it receives their queries and sends their replies"""
    ask: tuple[str, ...] = ()
    """keys it queries: it receives their replies"""
    publish: tuple[str, ...] = ()
    subscribe: tuple[str, ...] = ()
    tokens: tuple[str, ...] = ()
    """liveliness tokens it declares"""


def student_principal(name: str) -> str:
    return STUDENT_PREFIX + keys.check_param("student name", name)


def service_principal(service: str, name: str | None = None) -> str:
    """The principal a service of the table runs as (a student's includes its name)."""
    table.by_name(service)  # a KeyError names the services
    return student_principal(name or "mlp") if service == "student" else service


def principals(students: tuple[str, ...] | list[str] = DEFAULT_STUDENTS) -> list[str]:
    """Every principal of a mesh with these students: the operator, then the table's services."""
    out = [OPERATOR]
    for row in table.SERVICES:
        out += [student_principal(s) for s in students] if row.name == "student" else [row.name]
    return out


def _owned(segment: str, kind: str) -> list[Endpoint]:
    return [e for e in keys.ENDPOINTS if e.kind == kind and e.template.split("/")[0] == segment]


def grants(principal: str, prefix: str | None = None) -> Grants:
    """What ``principal`` may do under ``prefix``; raise SecureConfigError for an unknown one."""
    p = keys.prefix(prefix)
    query_endpoints = [e for e in keys.ENDPOINTS if e.kind == "query"]
    if principal == OPERATOR:
        return Grants(ask=tuple(e.pattern(p) for e in query_endpoints),
                      subscribe=tuple(e.pattern(p) for e in keys.ENDPOINTS if e.kind == "publish"))
    if principal.startswith(STUDENT_PREFIX):
        name = keys.check_param("student name", principal[len(STUDENT_PREFIX):])
        row, own = table.by_name("student"), {"name": name}
        instance = name  # a student's instance is its name (services/student/service.py): its health is its own
    else:
        try:
            row = table.by_name(principal)
        except KeyError:
            raise SecureConfigError(f"{principal!r} is no principal of the mesh; the principals are "
                                    f"{', '.join(principals())} (a student: {STUDENT_PREFIX}NAME)") from None
        if row.name == "student":
            raise SecureConfigError(f"a student's principal names it: {STUDENT_PREFIX}NAME")
        own, instance = {}, None
    health = {"service": row.name, **({"instance": instance} if instance else {})}
    return Grants(
        serve=tuple(e.pattern(p, **own) for e in _owned(row.segment, "query")) + (keys.HEALTH.pattern(p, **health),),
        ask=tuple(e.pattern(p) for e in ASKS.get(row.name, ())),
        publish=tuple(e.pattern(p, **own) for e in _owned(row.segment, "publish")),
        subscribe=tuple(e.pattern(p) for e in SUBSCRIBES.get(row.name, ())),
        tokens=(keys.ALIVE.pattern(p, **health),),
    )


def _rule(rule_id: str, messages: list[str], flow: str, key_exprs: tuple[str, ...] | list[str]) -> dict:
    return {"id": rule_id, "messages": messages, "flows": [flow], "permission": "allow", "key_exprs": list(key_exprs)}


def acl(principal_names: list[str], prefix: str | None = None) -> dict:
    """The router's ``access_control`` section: deny by default, each principal its grants.

    A flow is as the router sees it: ``ingress`` from the principal's connection, ``egress``
    towards it. Serving needs the queries to go out to the server and its replies to come in;
    asking the reverse. Every principal may discover who is live (liveliness queries and
    subscriptions on ``alive/**``); nobody may ``delete``, and only the owner publishes.
    """
    p = keys.prefix(prefix)
    alive = [f"{p}/alive/**"]
    rules = [_rule("discover", ["liveliness_query", "declare_liveliness_subscriber"], "ingress", alive),
             _rule("discover-tokens", ["liveliness_token"], "egress", alive)]
    subjects, policies = [], []
    for name in principal_names:
        g = grants(name, p)
        mine = ["discover", "discover-tokens"]
        for suffix, messages, flow, key_exprs in (
            ("serve", ["declare_queryable", "reply"], "ingress", g.serve),
            ("serve-queries", ["query"], "egress", g.serve),
            ("ask", ["query"], "ingress", g.ask),
            ("ask-replies", ["reply"], "egress", g.ask),
            ("publish", ["put"], "ingress", g.publish),
            ("publish-matching", ["declare_subscriber"], "egress", g.publish),  # a publisher learns who listens
            ("subscribe", ["declare_subscriber"], "ingress", g.subscribe),
            ("subscribe-samples", ["put"], "egress", g.subscribe),
            ("announce", ["liveliness_token"], "ingress", g.tokens),
        ):
            if key_exprs:
                rules.append(_rule(f"{name}-{suffix}", messages, flow, key_exprs))
                mine.append(f"{name}-{suffix}")
        subjects.append({"id": name, "usernames": [name], "cert_common_names": [name]})
        policies.append({"id": name, "rules": mine, "subjects": [name]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


# -- credentials and Zenoh configuration ---------------------------------------------------------

REPO = Path(__file__).resolve().parents[2]


def credentials_dir(value: str | None) -> str | None:
    """``LMDPGN_SECURE``'s value as an absolute folder (processes started elsewhere find it): unset,
    empty or ``0`` for the plain profile, ``1`` for the repository's deploy/certs/out."""
    if not value or value == "0":
        return None
    return str(REPO / DEFAULT_DIR if value == "1" else Path(value).resolve())


def _file(folder: str, name: str, what: str, must_exist: bool = True) -> str:
    path = Path(folder) / name
    if must_exist and not path.is_file():
        raise SecureConfigError(f"{what} {path} is missing: run `make certs` (or copy this host's credentials into {folder})")
    return str(path)


def password(folder: str, principal: str) -> str:
    return Path(_file(folder, f"{principal}.password", f"the password of {principal!r}")).read_text().strip()


def users(folder: str) -> list[str]:
    """The principals of the router's dictionary (``users.txt``: one ``user:password`` a line)."""
    text = Path(_file(folder, "users.txt", "the router's user/password dictionary")).read_text()
    return [line.split(":", 1)[0].strip() for line in text.splitlines() if ":" in line]


def check_endpoints(endpoints: list[str], what: str) -> list[str]:
    """The secure profile speaks TLS only: a tcp/ or udp/ endpoint would carry the mesh in clear."""
    clear = [e for e in endpoints if not e.startswith("tls/")]
    if clear:
        raise SecureConfigError(f"the secure profile {what} tls/ endpoints only, not {', '.join(clear)} "
                                f"(e.g. tls/192.0.2.10:{DEFAULT_PORT})")
    return endpoints


def client_config(folder: str, principal: str, connect: list[str], secret: str | None = None,
                  must_exist: bool = True) -> dict:
    """A client's Zenoh configuration for ``principal`` (its password read from the folder unless
    ``secret`` is given). Paths are as ``folder`` is written: relative ones to the working directory."""
    def f(name, what):
        return _file(folder, name, what, must_exist)
    return {
        "mode": "client",
        "connect": {"endpoints": check_endpoints(list(connect), "connects to")},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {
            "link": {"tls": {
                "root_ca_certificate": f("ca.pem", "the mesh's CA certificate"),
                "connect_certificate": f(f"{principal}.pem", f"the certificate of {principal!r}"),
                "connect_private_key": f(f"{principal}.key", f"the private key of {principal!r}"),
                "enable_mtls": True,
                "verify_name_on_connect": True,
            }},
            "auth": {"usrpwd": {"user": principal, "password": secret if secret is not None else password(folder, principal)}},
        },
    }


def router_config(folder: str, listen: list[str], prefix: str | None = None,
                  principal_names: list[str] | None = None, must_exist: bool = True) -> dict:
    """The router's Zenoh configuration: TLS listener, mutual certificates, the user dictionary and
    the ACL of ``principal_names`` (default: every principal of the dictionary)."""
    def f(name, what):
        return _file(folder, name, what, must_exist)
    names = principal_names if principal_names is not None else [u for u in users(folder) if u != ROUTER]
    return {
        "mode": "router",
        "listen": {"endpoints": check_endpoints(list(listen), "listens on")},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {
            "link": {"tls": {
                "root_ca_certificate": f("ca.pem", "the mesh's CA certificate"),
                "listen_certificate": f("router.pem", "the router's certificate"),
                "listen_private_key": f("router.key", "the router's private key"),
                "enable_mtls": True,
            }},
            "auth": {"usrpwd": {"dictionary_file": f("users.txt", "the router's user/password dictionary")}},
        },
        "access_control": acl(names, prefix),
    }


# -- deploy/zenoh/secure/: the same configurations written out -----------------------------------

DEPLOY_DIR = REPO / "deploy" / "zenoh" / "secure"
_HEADER = """// GENERATED by `python -m services.mesh.secure write` from services/mesh/table.py and protocol/keys.py;
// tests/secure/test_acl.py checks it is current. Do not edit: change the table or services/mesh/secure.py.
"""


def json5(value, indent: str = "") -> str:
    """``value`` as JSON5 that reads like the Zenoh examples: bare keys, short parts on one line."""
    if isinstance(value, dict):
        items = [f"{k if k.isidentifier() else json.dumps(k)}: {json5(v, indent + '  ')}" for k, v in value.items()]
        one_line = "{ " + ", ".join(items) + " }"
        if len(indent) + len(one_line) <= 100 and "\n" not in one_line:
            return one_line
        return "{\n" + "".join(f"{indent}  {item},\n" for item in items) + indent + "}"
    if isinstance(value, list):
        parts = [json5(v, indent + "  ") for v in value]
        one_line = "[" + ", ".join(parts) + "]"
        if len(indent) + len(one_line) <= 100 and "\n" not in one_line:
            return one_line
        return "[\n" + "".join(f"{indent}  {part},\n" for part in parts) + indent + "]"
    return json.dumps(value)


def _render(config: dict, usage: str) -> str:
    return _HEADER + "".join(f"// {line}\n" for line in usage.splitlines()) + json5(config) + "\n"


def deploy_files(students: tuple[str, ...] = DEFAULT_STUDENTS) -> dict[str, str]:
    """file name -> text of every file of deploy/zenoh/secure/, for the default prefix, endpoint and
    credentials folder (paths relative to the repository root, where every make target runs)."""
    names, folder = principals(students), DEFAULT_DIR
    files = {"router.json5": _render(router_config(folder, [TLS_DEFAULT_ENDPOINT], keys.DEFAULT_PREFIX, names, must_exist=False),
                                     "The secure router, for zenohd or `lmdpgn router --zenoh-config` from the repository root.\n"
                                     "On a lab network replace 127.0.0.1 by this host's address (its certificate must name it:\n"
                                     "make certs HOSTS=...). `lmdpgn router --secure 1 --listen tls/ADDR:7447` builds the same.")}
    for name in names:
        files[f"{name}.json5"] = _render(
            client_config(folder, name, [TLS_DEFAULT_ENDPOINT], secret=f"<the contents of {folder}/{name}.password>", must_exist=False),
            f"Principal {name!r} as a client, for a process that reads Zenoh files (a container, a foreign client):\n"
            f"copy it, put the password in and the router's address. lmdpgn itself needs no file:\n"
            f"LMDPGN_SECURE={folder} builds this from the credentials folder.")
    return files


def check_deploy_files(directory: Path = DEPLOY_DIR) -> list[str]:
    """The files of deploy/zenoh/secure/ that are missing, differ or are left over."""
    want = deploy_files()
    have = {p.name for p in directory.glob("*.json5")} if directory.is_dir() else set()
    problems = [f"{n}: missing" for n in sorted(set(want) - have)]
    problems += [f"{n}: not generated (left over)" for n in sorted(have - set(want))]
    problems += [f"{n}: differs" for n in sorted(set(want) & have) if (directory / n).read_text() != want[n]]
    return problems


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m services.mesh.secure", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("principals", help="print every principal (what make certs makes credentials for)")
    s.add_argument("--students", nargs="*", default=list(DEFAULT_STUDENTS), help="student names (default mlp)")
    sub.add_parser("write", help="write deploy/zenoh/secure/ from the table and the keys")
    sub.add_parser("check", help="exit 1 if deploy/zenoh/secure/ is not current")
    a = p.parse_args(argv)
    try:
        if a.cmd == "principals":
            print(" ".join(principals(a.students)))
            return 0
    except ValueError as exc:
        print(f"secure: {exc}", file=sys.stderr)
        return 2
    if a.cmd == "write":
        DEPLOY_DIR.mkdir(parents=True, exist_ok=True)
        for stale in {p.name for p in DEPLOY_DIR.glob("*.json5")} - set(deploy_files()):
            (DEPLOY_DIR / stale).unlink()
        for name, text in deploy_files().items():
            (DEPLOY_DIR / name).write_text(text)
        print(f"wrote {len(deploy_files())} files under {DEPLOY_DIR}")
        return 0
    problems = check_deploy_files()
    if problems:
        print("deploy/zenoh/secure/ is not current (run `python -m services.mesh.secure write`):\n  " + "\n  ".join(problems),
              file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
