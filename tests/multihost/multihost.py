"""The secure mesh across hosts, made of Linux network namespaces (``make test-multihost``).

Five "hosts", each a network namespace with one veth link to a bridge in a sixth (the hub), on
a private subnet that exists only inside these namespaces (nothing is added to the host's own
namespace, no route leaves them):

    router   lmdpgn router, listening on tls/ROUTER_IP:7447 only
    sim      the simulator (apartment) and the oracle
    teacher  the embedding service and the teacher; their trainers run here
    kd       the transfer module: ``lmdpgn distill`` and its data-set service; the evaluator
    student  ``lmdpgn train student``, the student mlp, and the ``lmdpgn eval`` that scores it

Every process runs the secure profile with its own principal's credentials (a private CA made
here with deploy/certs/make_certs.sh) and connects to the router's address, so every message
crosses the subnet and the router's access control. The run trains tiny models through the mesh
(FPV and LMD classifiers, an NNQL teacher), collects a short distillation data set, trains the
student on it, and scores it with ``lmdpgn eval --planner student:mlp`` from the student's host.
It also checks, across the hosts, that the student principal cannot drive the simulator and that
a plain TCP client is refused. Everything it made is removed at exit (processes by pid, then the
namespaces), also on SIGINT or SIGTERM; every wait is bounded.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from services.mesh import secure

ROOT = Path(__file__).resolve().parents[2]

PID = os.getpid()
TAG = f"lmd{PID}"
OCTET = 16 + PID % 200
SUBNET = f"10.213.{OCTET}"
HOSTS = {"router": 1, "sim": 2, "teacher": 3, "kd": 4, "student": 5}
ROUTER_IP = f"{SUBNET}.{HOSTS['router']}"
ENDPOINT = f"tls/{ROUTER_IP}:7447"
PREFIX = f"mh{PID}"
WS = "apartment"
FPV = "32"
"""first-person image side of the tiny models, pixels"""
STEP_TIMEOUT_S = 300
"""the most any one step of the run may take"""

TRAIN_EMBEDDING = ["--fpv-epochs", "1", "--fpv-per-class", "1", "--fpv-val-per-class", "1", "--fpv-image-size", FPV,
                   "--fpv-width", "8", "--fpv-augment", "false", "--fpv-threads", "1",
                   "--lmd-epochs", "2", "--lmd-per-class", "16", "--lmd-val-per-class", "2", "--lmd-threads", "1"]
TRAIN_TEACHER = ["--episodes", "64", "--parallel", "32", "--fpv-size", FPV, "--threads", "1"]
DISTILL = ["--episodes", "16", "--parallel", "16", "--fpv-size", FPV]
TRAIN_STUDENT = ["--epochs", "2", "--threads", "1"]


def ns(host: str) -> str:
    return f"{TAG}-{host}"


def sh(*argv: str, check: bool = True, timeout: float = 30.0) -> subprocess.CompletedProcess:
    return subprocess.run(list(argv), check=check, capture_output=True, text=True, timeout=timeout)


class Run:
    def __init__(self):
        self.tmp = Path(tempfile.mkdtemp(prefix=f"{TAG}-"))
        self.logs = self.tmp / "logs"
        self.logs.mkdir()
        self.procs: list[tuple[str, subprocess.Popen]] = []
        self.namespaces: list[str] = []
        self.env = {k: v for k, v in os.environ.items() if not k.startswith("LMDPGN_")}
        self.env.update(LMDPGN_SECURE=str(self.tmp / "certs"), LMDPGN_CONNECT=ENDPOINT, LMDPGN_PREFIX=PREFIX,
                        PYTHONUNBUFFERED="1")
        self.t0 = time.monotonic()

    def say(self, text: str) -> None:
        print(f"[{time.monotonic() - self.t0:6.1f} s] {text}", flush=True)

    # -- the network ---------------------------------------------------------------------------
    def network(self) -> None:
        hub = ns("hub")
        self._netns(hub)
        sh("ip", "-n", hub, "link", "add", "br0", "type", "bridge")
        sh("ip", "-n", hub, "link", "set", "br0", "up")
        for host, n in HOSTS.items():
            name = ns(host)
            self._netns(name)
            # both ends are created inside the namespaces: the host's own namespace is never touched
            sh("ip", "-n", hub, "link", "add", f"veth-{host}", "type", "veth", "peer", "name", "eth0", "netns", name)
            sh("ip", "-n", hub, "link", "set", f"veth-{host}", "master", "br0", "up")
            sh("ip", "-n", name, "addr", "add", f"{SUBNET}.{n}/24", "dev", "eth0")
            sh("ip", "-n", name, "link", "set", "eth0", "up")
            sh("ip", "-n", name, "link", "set", "lo", "up")
        self.say(f"network: {len(HOSTS)} namespaces on {SUBNET}.0/24, bridged in {hub}")

    def _netns(self, name: str) -> None:
        sh("ip", "netns", "add", name)
        self.namespaces.append(name)

    def credentials(self) -> None:
        sh("bash", str(ROOT / "deploy" / "certs" / "make_certs.sh"), "--out", str(self.tmp / "certs"), "--hosts", ROUTER_IP,
           *secure.principals(), timeout=60)
        self.say(f"credentials: a private CA, the router ({ROUTER_IP}) and {len(secure.principals())} principals")

    # -- processes -----------------------------------------------------------------------------
    def _argv(self, host: str, args: list[str]) -> list[str]:
        return ["ip", "netns", "exec", ns(host), sys.executable, "-m", "services.cli", *args]

    def start(self, host: str, name: str, *args: str) -> None:
        log = open(self.logs / f"{name}.log", "wb")  # noqa: SIM115  (held by the child for its life)
        proc = subprocess.Popen(self._argv(host, list(args)), cwd=self.tmp, env=self.env, stdout=log, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL)
        self.procs.append((name, proc))

    def job(self, host: str, what: str, *args: str, env: dict | None = None, expect: int = 0) -> subprocess.CompletedProcess:
        t = time.monotonic()
        done = subprocess.run(self._argv(host, list(args)), check=False, cwd=self.tmp, env={**self.env, **(env or {})}, capture_output=True,
                              text=True, timeout=STEP_TIMEOUT_S)
        (self.logs / f"{what}.log").write_text(done.stdout + done.stderr)
        if done.returncode != expect:
            raise AssertionError(f"{what} on {host} exited {done.returncode}, expected {expect}:\n{done.stderr[-3000:]}")
        self.say(f"{what} on {host}: {time.monotonic() - t:.1f} s")
        return done

    def wait_live(self, host: str, services: list[str], timeout: float = 120.0) -> None:
        """Wait, from ``host`` as the operator, until every named service is live (liveliness)."""
        probe = ("import sys; from services.mesh.config import MeshConfig, open_session; "
                 "from services.mesh.runtime import wait_for; s = open_session(MeshConfig.from_env()); "
                 f"wait_for(s, sys.argv[1:], timeout=5.0, prefix={PREFIX!r}); s.close()")
        deadline = time.monotonic() + timeout
        while True:  # the router may not accept connections yet: probe again, checking our processes between
            done = subprocess.run(["ip", "netns", "exec", ns(host), sys.executable, "-c", probe, *services], check=False, cwd=self.tmp,
                                  env=self.env, capture_output=True, text=True, timeout=60)
            if done.returncode == 0:
                self.say(f"live, seen from {host}: {', '.join(services)}")
                return
            self._check_processes()
            if time.monotonic() > deadline:
                raise AssertionError(f"not live after {timeout:g} s: {services}\n{done.stderr[-2000:]}")
            time.sleep(0.5)

    def reset_as(self, host: str, principal: str) -> str:
        """What a ``sim/{ws}/reset`` asked from ``host`` as ``principal`` gets: ``1 episode`` or the
        exception's name and message."""
        probe = ("from protocol import keys; from protocol.sim import ObserveSpec, ResetRequest; "
                 "from services.mesh.config import MeshConfig, open_session; from services.mesh.runtime import ask; "
                 "s = open_session(MeshConfig.from_env())\n"
                 f"try: r = ask(s, keys.SIM_RESET, ResetRequest(count=1, seed=0, observe=ObserveSpec(fpv=False, local_map=False)), "
                 f"timeout=5.0, prefix={PREFIX!r}, workspace={WS!r}); print(len(r.states), 'episode')\n"
                 "except Exception as e: print(type(e).__name__, e)\n"
                 "s.close()")
        done = subprocess.run(["ip", "netns", "exec", ns(host), sys.executable, "-c", probe], check=False, cwd=self.tmp,
                              env={**self.env, "LMDPGN_PRINCIPAL": principal}, capture_output=True, text=True, timeout=60)
        return (done.stdout.strip() or done.stderr.strip()).splitlines()[-1]

    def _check_processes(self) -> None:
        for name, proc in self.procs:
            if proc.poll() is not None:
                tail = (self.logs / f"{name}.log").read_text(errors="replace")[-3000:]
                raise AssertionError(f"{name} exited with {proc.returncode}:\n{tail}")

    def cleanup(self) -> None:
        for _, proc in reversed(self.procs):
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + 10.0
        for _, proc in self.procs:
            try:
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=5.0)
        for name in reversed(self.namespaces):
            # anything still inside a namespace of ours was started by this run: end it by pid
            for pid in sh("ip", "netns", "pids", name, check=False).stdout.split():
                try:
                    os.kill(int(pid), signal.SIGKILL)
                except (ProcessLookupError, ValueError):
                    pass
            sh("ip", "netns", "del", name, check=False)
        left = [n for n in self.namespaces if n in sh("ip", "netns", "list", check=False).stdout]
        if left:
            print(f"multihost: could not delete the namespaces {left}", file=sys.stderr)
        shutil.rmtree(self.tmp, ignore_errors=True)


def main() -> int:
    run = Run()

    def stop(signum, _frame):
        raise SystemExit(128 + signum)  # the finally below cleans up

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    try:
        run.network()
        run.credentials()
        teacher_dir, kd_dir, student_dir = (str(run.tmp / d) for d in ("teacher-data", "kd-data", "student-data"))
        run.start("router", "router", "router", "--listen", ENDPOINT)
        run.wait_live("router", ["router"])  # services give up at once when no router answers
        run.start("sim", "sim", "serve", "sim", "--workspace", WS)
        run.start("sim", "oracle", "serve", "oracle")
        run.start("teacher", "embedding", "serve", "embedding", "--data-dir", teacher_dir)
        run.start("teacher", "teacher", "serve", "teacher", "--data-dir", teacher_dir)
        run.wait_live("teacher", ["router", "sim", "oracle", "embedding", "teacher"])

        run.job("teacher", "train-embedding", "train", "embedding", "--workspace", WS, "--data-dir", teacher_dir, *TRAIN_EMBEDDING)
        run.job("teacher", "train-teacher", "train", "teacher", "--workspace", WS, "--data-dir", teacher_dir, *TRAIN_TEACHER)
        kd = json.loads(run.job("kd", "distill", "distill", "--workspace", WS, "--data-dir", kd_dir, "--json", *DISTILL).stdout
                        .strip().splitlines()[-1])
        assert kd["raw_samples"] > 0, kd
        run.start("kd", "distill", "serve", "distill", "--data-dir", kd_dir)
        run.start("kd", "evaluate", "serve", "evaluate", "--data-dir", kd_dir)
        run.wait_live("student", ["distill", "evaluate"])

        student = json.loads(run.job("student", "train-student", "train", "student", "--workspace", WS, "--name", "mlp",
                                     "--data-dir", student_dir, "--json", *TRAIN_STUDENT).stdout.strip().splitlines()[-1])
        assert student["samples"] > 0, student
        run.start("student", "student", "serve", "student", "--name", "mlp", "--data-dir", student_dir)
        run.wait_live("student", ["student"])

        score = json.loads(run.job("student", "eval-student", "eval", "--planner", "student:mlp", "--workspace", WS,
                                   "--episodes", "8", "--step-limit", "30", "--json").stdout.strip().splitlines()[-1])
        assert (score["planner"], score["episodes"], score["workspace"]) == ("student:mlp", 8, WS), score
        assert 0.0 <= score["success_rate"] <= 1.0 and score["collisions_per_episode"] >= 0.0, score
        run.say(f"student mlp scored across the hosts: success {100 * score['success_rate']:.0f}%, SPL {score['spl']:.3f}, "
                f"collisions/ep {score['collisions_per_episode']:.2f} ({kd['raw_samples']} raw samples, "
                f"{student['samples']} merged)")

        # the access control and the TLS listener, across the hosts
        for principal, want in (("operator", "1 episode"), ("student-mlp", "NoReply")):
            said = run.reset_as("student", principal)
            assert said.startswith(want), f"a reset of the simulator by {principal}: {said}"
            run.say(f"a reset of the simulator asked from the student's host as {principal}: {said}")
        plain = run.job("student", "plain-tcp-client", "status", "--connect", f"tcp/{ROUTER_IP}:7447",
                        env={"LMDPGN_SECURE": ""}, expect=2)
        assert "cannot reach" in plain.stderr, plain.stderr
        status = run.job("router", "status", "status", "--json")
        rows = json.loads(status.stdout)
        live = {row["service"] for row in (rows["services"] if isinstance(rows, dict) else rows)}
        assert live == {"router", "sim", "oracle", "embedding", "teacher", "distill", "evaluate", "student"}, live
        run.say("the student principal cannot drive the simulator; a plain TCP client is refused; "
                f"the operator sees {len(live)} services")
        print(f"multihost: PASSED in {time.monotonic() - run.t0:.0f} s", flush=True)
        return 0
    except (AssertionError, subprocess.SubprocessError) as exc:
        print(f"multihost: FAILED: {exc}", file=sys.stderr)
        for log in sorted(run.logs.glob("*.log")):
            print(f"--- {log.name} (last lines)\n" + "\n".join(log.read_text(errors="replace").splitlines()[-15:]), file=sys.stderr)
        return 1
    finally:
        run.cleanup()


if __name__ == "__main__":
    sys.exit(main())
