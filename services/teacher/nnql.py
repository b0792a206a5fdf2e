"""Nearest-neighbour Q-learning (NNQL): Shah and Xie, "Q-learning with Nearest Neighbors", NeurIPS 2018.

docs/design.md §5. Q(s, a) over the 13 actions is held at a growing set of *centres*, points of
the state space. A state is answered by its k nearest centres, weighted by a kernel of bandwidth
h; a state farther than h from every centre becomes a new centre.

Spec sheet
- States: float32 (N, D), D = 600 in production (the FPV reciprocal-rank embedding: L1-normalised,
  L2 norm ~0.35). Distances are Euclidean (L2), in embedding units.
- Actions: 0..12 as in ``protocol.actions``, robot frame.
- Q values: float32, in the units of the reward (metres of geodesic progress in docs/design.md §5),
  discounted by gamma.
- Update: Q(s,a) += alpha (R + gamma max_{a' safe} Q(s',a') - Q(s,a)); the increment goes to the
  centres that answered s, in proportion to their weights.

No Zenoh, no other service: the trainer and the service around this module do the I/O, and all
randomness (exploration) lives with the caller.
"""

from __future__ import annotations

import json
import zipfile
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, BinaryIO, Literal, NamedTuple

import numpy as np
import torch

from protocol.actions import NUM_ACTIONS
from protocol.limits import MAX_ARTEFACT_BYTES, MAX_TEACHER_CENTRES
from services.core import npz
from services.core.atomic import write_atomic
from services.teacher.ranks import best_safe_action


@dataclass(frozen=True)
class NNQLConfig:
    h: float = 0.2
    """bandwidth, L2 distance in embedding units: a state farther than h from every centre becomes
    a new centre; also the scale of the Gaussian kernel"""
    k: int = 4
    """how many nearest centres answer (vote for) a state"""
    kernel: Literal["gaussian", "uniform"] = "gaussian"
    """weights over the k nearest, normalised to sum 1: "gaussian" w_i ∝ exp(-d_i^2 / (2 h^2)),
    "uniform" w_i = 1/k"""
    alpha: float = 0.1
    """the learning rate alpha"""
    gamma: float = 0.9
    """the discount factor gamma"""
    init: Literal["neighbours", "zero"] = "neighbours"
    """a new centre's Q: the kernel vote of its k nearest existing centres at creation, or zeros
    (zero-initialised centres were measured much worse)"""
    dim: int = 600
    """dimension D of a state vector"""

    def __post_init__(self) -> None:
        if not self.h > 0:
            raise ValueError(f"bandwidth h must be > 0, got {self.h}")
        if self.k < 1:
            raise ValueError(f"k must be >= 1, got {self.k}")
        if self.kernel not in ("gaussian", "uniform"):
            raise ValueError(f"kernel must be 'gaussian' or 'uniform', got {self.kernel!r}")
        if not 0 < self.alpha <= 1:
            raise ValueError(f"alpha must be in (0, 1], got {self.alpha}")
        if not 0 <= self.gamma <= 1:
            raise ValueError(f"gamma must be in [0, 1], got {self.gamma}")
        if self.init not in ("neighbours", "zero"):
            raise ValueError(f"init must be 'neighbours' or 'zero', got {self.init!r}")
        if self.dim < 1:
            raise ValueError(f"dim must be >= 1, got {self.dim}")


FORMAT = "lmd-pgn/nnql/1"
"""Tag stored in every saved table, so that a foreign .npz is refused by name."""

_CHUNK_BYTES = 64 << 20
"""Largest scratch array of one query step, bytes: bounds the distance matrix (float32, queries x
centres) and the exact re-measure (float64, queries x k x D)."""

_INSERT_CHUNK = 256
"""States screened per step of add_centres; the in-chunk greedy pass is quadratic in this."""


class NNQLError(Exception):
    """A teacher table that cannot be read or written; the message is one sentence for a user."""


class Neighbours(NamedTuple):
    """The centres that answer each of N states, nearest first; k' = min(k, number of centres)."""

    index: np.ndarray
    """int64 (N, k'): centre indices"""
    weight: np.ndarray
    """float32 (N, k'): kernel weights; each row sums to 1"""
    distance: np.ndarray
    """float32 (N, k'): L2 distances, embedding units"""


class Answer(NamedTuple):
    """What add_centres returns: the Neighbours of each state after the insertions, and which
    states became centres."""

    index: np.ndarray
    """int64 (N, k'): centre indices"""
    weight: np.ndarray
    """float32 (N, k'): kernel weights; each row sums to 1"""
    distance: np.ndarray
    """float32 (N, k'): L2 distances, embedding units (0 for a state that became a centre)"""
    added: np.ndarray
    """bool (N,): the state became a new centre"""


class NNQL:
    """A growing table of centres (float32 (C, D)), their Q values (float32 (C, 13)) and visit counts."""

    def __init__(self, config: NNQLConfig | None = None, capacity: int = 1024) -> None:
        self.config = config or NNQLConfig()
        self._n = 0
        self._centres = np.zeros((0, self.config.dim), np.float32)
        self._q = np.zeros((0, NUM_ACTIONS), np.float32)
        self._counts = np.zeros(0, np.int64)
        self._sqnorm = np.zeros(0, np.float32)
        self._reserve(max(1, capacity))

    @classmethod
    def from_arrays(cls, centres: np.ndarray, q: np.ndarray, counts: np.ndarray | None = None,
                    config: NNQLConfig | None = None) -> "NNQL":
        """A table holding these centres as they are (no screening by h); the arrays are copied."""
        centres = np.asarray(centres, dtype=np.float32)
        if centres.ndim != 2:
            raise ValueError(f"want centres of shape (C, D), got {centres.shape}")
        config = config or NNQLConfig(dim=centres.shape[1])
        c = len(centres)
        q = np.asarray(q, dtype=np.float32)
        counts = np.zeros(c, np.int64) if counts is None else np.asarray(counts, dtype=np.int64)
        if centres.shape != (c, config.dim) or q.shape != (c, NUM_ACTIONS) or counts.shape != (c,):
            raise ValueError(f"want centres ({c}, {config.dim}), q ({c}, {NUM_ACTIONS}) and counts ({c},); "
                             f"got {centres.shape}, {q.shape} and {counts.shape}")
        table = cls(config, capacity=c)
        table._append(centres, q, counts)
        return table

    # -- the table ---------------------------------------------------------------------------

    @property
    def n_centres(self) -> int:
        return self._n

    @property
    def centres(self) -> np.ndarray:
        """float32 (C, D), read-only view."""
        return _read_only(self._centres[: self._n])

    @property
    def q(self) -> np.ndarray:
        """float32 (C, 13), read-only view."""
        return _read_only(self._q[: self._n])

    @property
    def counts(self) -> np.ndarray:
        """int64 (C,): how many updated states each centre has answered; read-only view."""
        return _read_only(self._counts[: self._n])

    def stats(self) -> dict[str, Any]:
        """Plain numbers for logs and the service's status reply."""
        n = self._n
        q, counts = self._q[:n], self._counts[:n]
        return {
            "n_centres": n,
            "capacity": len(self._centres),
            "dim": self.config.dim,
            "visits": int(counts.sum()),
            "visited_centres": int((counts > 0).sum()),
            "max_visits": int(counts.max()) if n else 0,
            "q_min": float(q.min()) if n else 0.0,
            "q_max": float(q.max()) if n else 0.0,
            "q_mean": float(q.mean()) if n else 0.0,
            "bytes": int(self._centres.nbytes + self._q.nbytes + self._counts.nbytes + self._sqnorm.nbytes),
        }

    def _reserve(self, extra: int) -> None:
        need = self._n + extra
        if need <= len(self._centres):
            return
        # Doubling makes a run of appends amortised O(1) per centre.
        cap = max(need, 2 * len(self._centres))
        n = self._n
        for name, shape in (("_centres", (cap, self.config.dim)), ("_q", (cap, NUM_ACTIONS)),
                            ("_counts", (cap,)), ("_sqnorm", (cap,))):
            old = getattr(self, name)
            new = np.zeros(shape, old.dtype)
            new[:n] = old[:n]
            setattr(self, name, new)

    def _append(self, x: np.ndarray, q: np.ndarray, counts: np.ndarray | None = None) -> None:
        m = len(x)
        self._reserve(m)
        n = self._n
        self._centres[n:n + m] = x
        self._q[n:n + m] = q
        self._counts[n:n + m] = 0 if counts is None else counts
        self._sqnorm[n:n + m] = np.einsum("ij,ij->i", self._centres[n:n + m], self._centres[n:n + m])
        self._n = n + m

    # -- answering states ---------------------------------------------------------------------

    def query(self, states: np.ndarray) -> Neighbours:
        """The k' = min(k, C) nearest centres of each state (float32 (N, D)), nearest first."""
        x = self._as_states(states)
        idx, d = self._knn(x)
        return Neighbours(idx, self._weights(d), d.astype(np.float32))

    def q_values(self, states: np.ndarray) -> np.ndarray:
        """float32 (N, 13): the kernel vote sum_i w_i Q[c_i]; zeros while there are no centres."""
        nb = self.query(states)
        return self._vote(nb.index, nb.weight)

    def greedy(self, states: np.ndarray, safe: np.ndarray) -> np.ndarray:
        """int64 (N,): argmax of Q over the safe actions (bool (N, 13)), lowest index on ties;
        0 for a row with no safe action."""
        return best_safe_action(self.q_values(states), safe)

    def _as_states(self, states: np.ndarray) -> np.ndarray:
        x = np.asarray(states, dtype=np.float32)
        if x.ndim != 2 or x.shape[1] != self.config.dim:
            raise ValueError(f"want states of shape (N, {self.config.dim}), got {x.shape}")
        if not np.isfinite(x).all():
            raise ValueError("states must be finite")
        # torch.from_numpy wants a writeable, C-ordered buffer (a caller may pass our read-only views).
        if not (x.flags.writeable and x.flags.c_contiguous):
            x = np.array(x, order="C")
        return x

    def _knn(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """int64 (N, k') indices and float64 (N, k') exact L2 distances, sorted by (distance, index).

        The float32 matmul form |a|^2 + |b|^2 - 2ab only ranks; the k' chosen are re-measured from
        differences in float64, so that a state equal to a centre is at distance 0 (the matmul
        form gives up to 3e-4 at norm ~0.3: the square root of cancellation error in d^2), and
        the h test of add_centres compares the same numbers whether states come in a batch or alone.
        """
        n, c = len(x), self._n
        kk = min(self.config.k, c)
        idx = np.zeros((n, kk), np.int64)
        if n == 0 or kk == 0:
            return idx, np.zeros((n, kk), np.float64)
        cn = min(c, max(_CHUNK_BYTES // 4, kk))
        qn = max(1, min(_CHUNK_BYTES // (4 * cn), _CHUNK_BYTES // (8 * kk * self.config.dim)))
        cent = torch.from_numpy(self._centres[:c])
        c2 = torch.from_numpy(self._sqnorm[:c])
        xt = torch.from_numpy(x)
        x2 = (xt * xt).sum(dim=1)
        with torch.no_grad():
            for q0 in range(0, n, qn):
                xq = xt[q0:q0 + qn]
                best_d = best_i = None
                for c0 in range(0, c, cn):
                    d2 = xq @ cent[c0:c0 + cn].T
                    d2.mul_(-2).add_(x2[q0:q0 + qn, None]).add_(c2[None, c0:c0 + cn]).clamp_(min=0)
                    dv, di = torch.topk(d2, min(kk, d2.shape[1]), dim=1, largest=False, sorted=False)
                    di += c0
                    if best_d is not None:
                        dv, di = torch.cat([best_d, dv], dim=1), torch.cat([best_i, di], dim=1)
                        dv, j = torch.topk(dv, kk, dim=1, largest=False, sorted=False)
                        di = torch.gather(di, 1, j)
                    best_d, best_i = dv, di
                idx[q0:q0 + len(xq)] = best_i.numpy()
        d = np.empty((n, kk), np.float64)
        for q0 in range(0, n, qn):
            d[q0:q0 + qn] = _distances(x[q0:q0 + qn], self._centres[idx[q0:q0 + qn]])
        order = np.lexsort((idx, d), axis=-1)
        return np.take_along_axis(idx, order, 1), np.take_along_axis(d, order, 1)

    def _weights(self, d: np.ndarray) -> np.ndarray:
        """float32 (N, k') kernel weights from float64 (N, k') distances; rows sum to 1."""
        if d.shape[1] == 0:
            return np.zeros(d.shape, np.float32)
        if self.config.kernel == "uniform":
            return np.full(d.shape, 1.0 / d.shape[1], np.float32)
        logit = -(d * d) / (2.0 * self.config.h ** 2)
        # Shifting by the row maximum leaves the normalised weights unchanged and keeps a state far
        # from every centre (d >> h, where exp underflows to 0) answered by its nearest.
        w = np.exp(logit - logit.max(axis=1, keepdims=True))
        return (w / w.sum(axis=1, keepdims=True)).astype(np.float32)

    def _vote(self, idx: np.ndarray, w: np.ndarray) -> np.ndarray:
        return _vote(w, self._q[idx])

    # -- growing and learning -----------------------------------------------------------------

    def add_centres(self, states: np.ndarray) -> Answer:
        """Make each state (float32 (N, D)) whose nearest centre is farther than h (strictly) a new
        centre, in order: a state within h of one inserted earlier in the same batch is not
        inserted, so a batch gives the same centres as N calls of one state.

        A new centre's Q is the kernel vote of its k nearest centres at that moment (those inserted
        earlier in the batch included), or zeros for init="zero"; its count starts at 0.
        Returns each state's Neighbours in the grown table, and which states were inserted.
        """
        x = self._as_states(states)
        added, answer = self._insert(x)
        idx, d = answer if answer is not None else self._knn(x)
        return Answer(idx, self._weights(d), d.astype(np.float32), added)

    def _insert(self, x: np.ndarray) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray] | None]:
        """Insert the far states of x; return the added mask and, when nothing was inserted, the
        (index, distance) answer of x, which is then already final."""
        h, k = self.config.h, self.config.k
        added = np.zeros(len(x), bool)
        screens = []
        for s0 in range(0, len(x), _INSERT_CHUNK):
            xs = x[s0:s0 + _INSERT_CHUNK]
            idx, d = self._knn(xs)
            screens.append((idx, d))
            cand = np.flatnonzero(d[:, 0] > h) if d.shape[1] else np.arange(len(xs))
            if len(cand) == 0:
                continue
            xc = xs[cand]
            kept: list[int] = []
            to_kept: list[np.ndarray] = []  # distances from each kept candidate to those kept before it
            for j in range(len(cand)):
                dj = _distances(xc[j][None], xc[kept][None])[0]
                if (dj <= h).any():
                    continue
                kept.append(j)
                to_kept.append(dj)
            new_q = np.zeros((len(kept), NUM_ACTIONS), np.float32)
            if self.config.init == "neighbours":
                for jj, j in enumerate(kept):
                    # The k nearest among the table before this chunk (its top k is enough) and the
                    # centres this chunk has inserted so far; ties go to the older (lower) index,
                    # as in _knn.
                    dist = np.concatenate([d[cand[j]], to_kept[jj]])
                    rows = np.concatenate([self._q[idx[cand[j]]], new_q[:jj]])
                    if len(dist) == 0:
                        continue
                    sel = np.argsort(dist, kind="stable")[:k]
                    new_q[jj] = _vote(self._weights(dist[sel][None]), rows[sel][None])[0]
            inserted = cand[kept]
            added[s0 + inserted] = True
            self._append(xs[inserted], new_q)
        if added.any() or not screens:
            return added, None
        return added, (np.concatenate([s[0] for s in screens]), np.concatenate([s[1] for s in screens]))

    def update(self, states: np.ndarray, actions: np.ndarray, rewards: np.ndarray,
               next_states: np.ndarray, next_safe: np.ndarray, terminal: np.ndarray) -> float:
        """One Q-learning step on a batch of N transitions; returns the mean |TD error| (reward units).

        states, next_states: float32 (N, D); actions: int (N,) in 0..12; rewards: (N,) metres (the
        caller adds any success bonus or collision penalty); next_safe: bool (N, 13), the safe mask
        at the next state; terminal: bool (N,), the transition reached the goal.

        add_centres(states) runs first (next states are not inserted). Then, with Q(s,.) the kernel
        vote of the centres answering s:
            target = R + gamma * max_{a' safe at s'} Q(s', a')   (R alone if terminal; a next state
                                                                 with no safe action bootstraps 0)
            Q[c_i, a] += alpha * w_i * (target - Q(s, a))  for each answering centre c_i.
        Batch semantics: every target and Q(s, a) is computed from the table as it stands after the
        insertions and before any increment; the increments are then summed in with np.add.at. A
        batch therefore equals the same updates applied one at a time whenever they touch disjoint
        centres (states' and next states' answers alike), and is the sum of their increments
        otherwise. Each answering centre's visit count goes up by 1 per transition.
        """
        x = self._as_states(states)
        xn = self._as_states(next_states)
        n = len(x)
        actions = np.asarray(actions)
        rewards = np.asarray(rewards, dtype=np.float64)
        next_safe = np.asarray(next_safe, dtype=bool)
        terminal = np.asarray(terminal, dtype=bool)
        if (len(xn) != n or actions.shape != (n,) or rewards.shape != (n,) or terminal.shape != (n,)
                or next_safe.shape != (n, NUM_ACTIONS)):
            raise ValueError(f"want {n} transitions: actions, rewards, terminal (N,), next_safe (N, {NUM_ACTIONS}) "
                             f"and next_states (N, D); got {actions.shape}, {rewards.shape}, {terminal.shape}, "
                             f"{next_safe.shape} and {xn.shape}")
        if not np.issubdtype(actions.dtype, np.integer) or n and (actions.min() < 0 or actions.max() >= NUM_ACTIONS):
            raise ValueError(f"actions must be integers in 0..{NUM_ACTIONS - 1}")
        if not np.isfinite(rewards).all():
            raise ValueError("rewards must be finite")
        if n == 0:
            return 0.0
        _, answer = self._insert(x)
        if answer is None:
            idx_all, d_all = self._knn(np.concatenate([x, xn]))
            idx, d, idx_n, d_n = idx_all[:n], d_all[:n], idx_all[n:], d_all[n:]
        else:
            (idx, d), (idx_n, d_n) = answer, self._knn(xn)
        w, w_n = self._weights(d), self._weights(d_n)
        rows = np.arange(n)
        q_sa = self._vote(idx, w)[rows, actions].astype(np.float64)
        q_next = self._vote(idx_n, w_n)
        best = best_safe_action(q_next, next_safe)
        bootstrap = np.where(next_safe.any(axis=1) & ~terminal, q_next[rows, best], 0.0)
        td = rewards + self.config.gamma * bootstrap - q_sa
        np.add.at(self._q, (idx, actions[:, None]), (self.config.alpha * w * td[:, None]).astype(np.float32))
        np.add.at(self._counts, idx, 1)
        return float(np.abs(td).mean())

    # -- files --------------------------------------------------------------------------------

    def save(self, path: str | Path, meta: dict[str, Any]) -> Path:
        """Write the table atomically to one .npz: centres, q, counts, the config and the caller's
        meta (workspace, embedding model, seed, episodes, transitions...) as JSON."""
        try:
            meta_json = json.dumps(meta, sort_keys=True)
        except (TypeError, ValueError) as e:
            raise NNQLError(f"the teacher table's meta is not JSON-serialisable ({e})") from e
        config_json = json.dumps(asdict(self.config), sort_keys=True)

        def write(f: BinaryIO) -> None:
            np.savez(f, format_version=np.array(FORMAT), centres=self.centres, q=self.q, counts=self.counts,
                     config=np.array(config_json), meta=np.array(meta_json))

        try:
            return write_atomic(path, write)
        except OSError as e:
            raise NNQLError(f"could not write the teacher table to {path} ({e})") from e

    @classmethod
    def load(cls, path: str | Path) -> tuple["NNQL", dict[str, Any]]:
        """Read a table written by save; returns it and its meta. Raises NNQLError for a missing,
        corrupt or foreign file."""
        try:
            heads = npz.shapes(path)
            if npz.nbytes(heads) > MAX_ARTEFACT_BYTES or npz.rows(heads, "centres") > MAX_TEACHER_CENTRES:
                raise NNQLError(f"{path} claims {npz.rows(heads, 'centres')} centres and {npz.nbytes(heads)} bytes, over the "
                                f"limits of {MAX_TEACHER_CENTRES} centres and {MAX_ARTEFACT_BYTES} bytes")
            z = np.load(path, allow_pickle=False)
            if not isinstance(z, np.lib.npyio.NpzFile):
                raise NNQLError(f"{path} is not a teacher table (not an .npz archive)")
            with z:
                if "format_version" not in z.files or str(z["format_version"][()]) != FORMAT:
                    raise NNQLError(f"{path} is not a teacher table of format {FORMAT}")
                config = NNQLConfig(**json.loads(str(z["config"][()])))
                meta = json.loads(str(z["meta"][()]))
                centres, q, counts = z["centres"], z["q"], z["counts"]
        except FileNotFoundError as e:
            raise NNQLError(f"there is no teacher table at {path}") from e
        except (OSError, ValueError, TypeError, KeyError, EOFError, zipfile.BadZipFile) as e:
            raise NNQLError(f"{path} is not a readable teacher table ({type(e).__name__}: {e})") from e
        if not isinstance(meta, dict):
            raise NNQLError(f"{path} is not a teacher table (its meta is not a JSON object)")
        if (centres.dtype != np.float32 or q.dtype != np.float32 or not np.issubdtype(counts.dtype, np.integer)
                or not (np.isfinite(centres).all() and np.isfinite(q).all())):
            raise NNQLError(f"{path} is not a teacher table (wrong dtypes or non-finite values)")
        try:
            return cls.from_arrays(centres, q, counts, config), meta
        except ValueError as e:
            raise NNQLError(f"{path} is not a teacher table ({e})") from e


def _distances(x: np.ndarray, c: np.ndarray) -> np.ndarray:
    """float64 (N, m) L2 distances from x (N, D) to c (N, m, D), from differences (no cancellation)."""
    diff = c.astype(np.float64) - x[:, None, :].astype(np.float64)
    return np.sqrt(np.einsum("nmd,nmd->nm", diff, diff))


def _vote(w: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """float32 (N, 13): sum_i w_i rows_i for weights (N, k') and Q rows (N, k', 13); zeros if k' = 0.

    One function for queries and for a new centre's initial Q, so that both sum in the same order
    and a batch of insertions matches insertions one at a time."""
    if w.shape[1] == 0:
        return np.zeros((len(w), NUM_ACTIONS), np.float32)
    return np.einsum("nk,nka->na", w, rows)


def _read_only(a: np.ndarray) -> np.ndarray:
    a = a.view()
    a.flags.writeable = False
    return a
