"""``qpu``: the QUBO on a D-Wave quantum annealer through a minor embedding.

Pipeline per solve (DESIGN.md §3):

1. the QUBO (:meth:`RouteProblem.bqm`) is turned into its Ising form (h, J);
2. a minor embedding into the QPU's working graph is found with ``minorminer`` — or reused:
   embeddings are cached under a signature of the problem's interaction graph (variable count
   and edge set), so while the fleet's conflict structure does not change from one control
   cycle to the next, no cycle pays for embedding again;
3. the chain strength is chosen by uniform torque compensation
   (``dwave.embedding.chain_strength.uniform_torque_compensation``, in source units);
4. the embedded problem is rescaled once into the QPU's ``h_range`` / ``j_range`` (what
   ``auto_scale`` does on the QPU) and sent with ``auto_scale=False``, so the scale used is
   known and reported;
5. samples are unembedded with majority vote over each chain; the chain-break rate is reported.

Offline and in tests the QPU is ``dwave.system.testing.MockDWaveSampler`` (``mock=True`` builds
one, with simulated annealing standing in for the anneal; or pass ``sampler=``). Without a mock,
the API token comes from D-Wave's usual configuration (``dwave config create`` or the
``DWAVE_API_TOKEN`` environment variable); without one the backend is unavailable ("no API
token") and ``solve`` raises :class:`BackendUnavailable`.
"""

from __future__ import annotations

import hashlib
import time
import warnings
from collections import OrderedDict

import numpy as np

from .base import (
    Availability,
    BackendError,
    BackendUnavailable,
    ProblemTooLargeError,
    QuboBackend,
    check_seed,
    lazy_import,
)

_TOPOLOGIES = ("pegasus", "chimera", "zephyr")
_DEFAULT_SHAPES = {"pegasus": [6], "chimera": [8, 8, 4], "zephyr": [3, 4]}


def graph_signature(bqm) -> str:
    """Hash of a BQM's interaction graph: variable labels and the set of its edges."""
    variables = list(bqm.variables)
    index = {v: k for k, v in enumerate(variables)}
    edges = np.array(sorted(tuple(sorted((index[u], index[v]))) for u, v in bqm.quadratic),
                     dtype=np.int64).reshape(-1, 2)
    h = hashlib.blake2b(digest_size=16)
    h.update(repr(variables).encode())
    h.update(edges.tobytes())
    return h.hexdigest()


def configured_token() -> str | None:
    """The D-Wave API token from the usual config file / environment, or None."""
    try:
        from dwave.cloud.config import load_config
    except ImportError:
        return None
    try:
        cfg = load_config()
    except Exception:  # an unreadable config file counts as no configuration
        return None
    return cfg.get("token") or None


class QpuBackend(QuboBackend):
    """D-Wave QPU (or its mock) through a cached minor embedding.

    Args:
        num_reads: anneals per solve.
        annealing_time_us: anneal duration (µs) per read.
        chain_strength_prefactor: prefactor of uniform torque compensation (dwave default
            1.414).
        sampler: a structured dimod sampler standing in for ``DWaveSampler`` (tests:
            ``MockDWaveSampler(topology_type='pegasus', topology_shape=[6])``).
        mock: build a ``MockDWaveSampler`` of ``topology`` / ``topology_shape`` whose anneal
            is simulated annealing (``mock_sweeps`` sweeps per read, seeded per solve).
        topology, topology_shape: the mock's graph ("pegasus", "chimera" or "zephyr").
        solver: D-Wave solver name or feature filter for a real QPU (default: config's).
        reads_per_call: reads per sampler call; the time limit is checked between calls
            (default: all reads in one call, as a real QPU should be used).
        embedding_timeout_s: upper bound on minorminer's search (also bounded by the solve's
            time limit).
        embedding_tries: minorminer restarts.
        max_cached_embeddings: embeddings kept (least recently used dropped).
    """

    requires = ("dwave.system", "dwave-system")

    def __init__(self, num_reads: int = 100, annealing_time_us: float = 20.0,
                 chain_strength_prefactor: float = 1.414, sampler=None, mock: bool = False,
                 topology: str = "pegasus", topology_shape: list[int] | None = None,
                 mock_sweeps: int = 200, solver=None, reads_per_call: int | None = None,
                 embedding_timeout_s: float = 60.0, embedding_tries: int = 10,
                 max_cached_embeddings: int = 8):
        super().__init__()
        for key, val in (("num_reads", num_reads), ("mock_sweeps", mock_sweeps),
                         ("embedding_tries", embedding_tries),
                         ("max_cached_embeddings", max_cached_embeddings)):
            if isinstance(val, bool) or not isinstance(val, int) or val < 1:
                raise ValueError(f"qpu: {key} must be an integer >= 1, got {val!r}")
        if reads_per_call is not None and (
            isinstance(reads_per_call, bool) or not isinstance(reads_per_call, int)
            or reads_per_call < 1
        ):
            raise ValueError(f"qpu: reads_per_call must be None or an integer >= 1, "
                             f"got {reads_per_call!r}")
        for key, val in (("annealing_time_us", annealing_time_us),
                         ("chain_strength_prefactor", chain_strength_prefactor),
                         ("embedding_timeout_s", embedding_timeout_s)):
            if isinstance(val, bool) or not isinstance(val, (int, float)) or not val > 0:
                raise ValueError(f"qpu: {key} must be a number > 0, got {val!r}")
        if topology not in _TOPOLOGIES:
            raise ValueError(f"qpu: topology must be one of {_TOPOLOGIES}, got {topology!r}")
        if sampler is not None and mock:
            raise ValueError("qpu: give either sampler= or mock=True, not both")
        self.num_reads = num_reads
        self.annealing_time_us = float(annealing_time_us)
        self.chain_strength_prefactor = float(chain_strength_prefactor)
        self.mock = bool(mock)
        self.topology = topology
        self.topology_shape = list(topology_shape or _DEFAULT_SHAPES[topology])
        self.mock_sweeps = mock_sweeps
        self.solver = solver
        self.reads_per_call = reads_per_call
        self.embedding_timeout_s = float(embedding_timeout_s)
        self.embedding_tries = embedding_tries
        self.max_cached_embeddings = max_cached_embeddings
        self._sampler = sampler
        self._target_edges = None
        self._embeddings: OrderedDict[str, dict] = OrderedDict()
        #: embeddings computed by minorminer over this backend's life (cache misses)
        self.embeddings_computed = 0

    # -- the sampler -------------------------------------------------------------------------

    def availability(self) -> Availability:
        base = super().availability()
        if not base:
            return base
        try:
            import minorminer  # noqa: F401
        except ImportError as exc:
            return Availability(False, f"not installed: minorminer ({exc}); pip install "
                                       "minorminer")
        if self._sampler is not None or self.mock:
            return Availability(True)
        if configured_token() is None:
            return Availability(False, "no API token (set DWAVE_API_TOKEN or run "
                                       "'dwave config create')")
        return Availability(True)

    @property
    def sampler(self):
        """The structured sampler (built on first use)."""
        if self._sampler is None:
            avail = self.availability()
            if not avail:
                raise BackendUnavailable(f"qpu: {avail.reason}")
            if self.mock:
                testing = lazy_import("dwave.system.testing", "dwave-system")
                samplers = lazy_import("dwave.samplers", "dwave-samplers")
                self._sampler = testing.MockDWaveSampler(
                    topology_type=self.topology, topology_shape=self.topology_shape,
                    substitute_sampler=samplers.SimulatedAnnealingSampler(),
                    substitute_kwargs={"num_sweeps": self.mock_sweeps},
                    parameter_warnings=False,
                )
            else:
                system = lazy_import("dwave.system", "dwave-system")
                try:
                    self._sampler = system.DWaveSampler(
                        **({"solver": self.solver} if self.solver is not None else {}))
                except Exception as exc:  # cloud-client errors: auth, no solver, network
                    raise BackendUnavailable(
                        f"qpu: cannot open a D-Wave QPU solver: {type(exc).__name__}: {exc}"
                    ) from exc
        return self._sampler

    @property
    def is_mock(self) -> bool:
        return type(self.sampler).__name__ == "MockDWaveSampler"

    def _target(self):
        """(edge list, adjacency) of the QPU's working graph."""
        if self._target_edges is None:
            edges = [tuple(e) for e in self.sampler.edgelist]
            adjacency = {q: set() for q in self.sampler.nodelist}
            for u, v in edges:
                adjacency[u].add(v)
                adjacency[v].add(u)
            self._target_edges = (edges, adjacency)
        return self._target_edges

    # -- embedding ---------------------------------------------------------------------------

    def embedding_for(self, bqm, *, seed: int | None, timeout_s: float) -> tuple[dict, bool]:
        """(embedding, cache_hit) for the interaction graph of ``bqm``.

        Raises:
            ProblemTooLargeError: minorminer found no embedding within the time allowed.
        """
        key = graph_signature(bqm)
        hit = self._embeddings.get(key)
        if hit is not None:
            self._embeddings.move_to_end(key)
            return hit, True
        minorminer = lazy_import("minorminer", "minorminer")
        source = list(bqm.quadratic)
        target, _ = self._target()
        params = {"timeout": max(0.1, timeout_s), "tries": self.embedding_tries}
        if seed is not None:
            params["random_seed"] = seed
        emb = minorminer.find_embedding(source, target, **params) if source else {}
        emb = {v: list(c) for v, c in emb.items()}
        isolated = [v for v in bqm.variables if v not in emb]
        if source and not all(v in emb for u_v in source for v in u_v):
            emb = {}
        if source and not emb:
            raise ProblemTooLargeError(
                f"qpu: no minor embedding of {len(bqm)} variables / {len(source)} interactions "
                f"into the {len(self.sampler.nodelist)}-qubit working graph found within "
                f"{params['timeout']:.1f} s; use the 'hybrid' backend for this problem"
            )
        # Variables without interactions get one free qubit each.
        used = {q for c in emb.values() for q in c}
        free = [q for q in self.sampler.nodelist if q not in used]
        if len(free) < len(isolated):
            raise ProblemTooLargeError(
                f"qpu: {len(isolated)} isolated variables but only {len(free)} free qubits"
            )
        for v, q in zip(isolated, free):
            emb[v] = [q]
        self.embeddings_computed += 1
        self._embeddings[key] = emb
        while len(self._embeddings) > self.max_cached_embeddings:
            self._embeddings.popitem(last=False)
        return emb, False

    # -- sampling ----------------------------------------------------------------------------

    def sample_bqm(self, bqm, *, num_reads: int, seed: int | None, deadline: float):
        """Sample any BQM through the cached embedding.

        Returns:
            (sampleset over ``bqm``'s variables, info dict).
        """
        dimod = lazy_import("dimod", "dimod")
        embedding = lazy_import("dwave.embedding", "dwave-system")
        sampler = self.sampler
        rng = np.random.default_rng(seed)
        t0 = time.perf_counter()
        emb, hit = self.embedding_for(
            bqm, seed=None if seed is None else int(rng.integers(2**31 - 1)),
            timeout_s=min(self.embedding_timeout_s, max(0.1, deadline - t0)))
        t_embed = time.perf_counter() - t0
        spin = bqm.change_vartype(dimod.SPIN, inplace=False)
        target, chain_strength, scale, h_range, j_range = self._embed(sampler, spin, emb)
        mock = self.is_mock
        sets, done, qpu_access_us = self._read(sampler, target, num_reads, seed, rng,
                                               deadline, mock)
        raw = dimod.concatenate(sets) if len(sets) > 1 else sets[0]
        unembedded = embedding.unembed_sampleset(
            raw, emb, spin, chain_break_method=embedding.majority_vote,
            chain_break_fraction=True)
        chain_lengths = [len(c) for c in emb.values()]
        info = {
            "embedding_cache_hit": hit,
            "embeddings_computed": self.embeddings_computed,
            "embedding_s": t_embed,
            "num_qubits": int(sum(chain_lengths)),
            "max_chain_length": int(max(chain_lengths, default=0)),
            "mean_chain_length": float(np.mean(chain_lengths)) if chain_lengths else 0.0,
            "chain_strength": chain_strength,
            "scale": scale,
            "h_range": h_range,
            "j_range": j_range,
            "chain_break_rate": float(np.mean(unembedded.record.chain_break_fraction))
            if len(unembedded) else 0.0,
            "num_reads": done,
            "annealing_time_us": self.annealing_time_us,
            "qpu_access_time_us": qpu_access_us,
            "mock": mock,
            "stopped_by_time": done < num_reads,
        }
        return unembedded.change_vartype(dimod.BINARY, inplace=False), info

    def _embed(self, sampler, spin, emb: dict):
        """The Ising model ``spin`` embedded with chains of uniform torque compensation and
        rescaled into the QPU's ranges: ``(target, chain_strength, scale, h_range,
        j_range)``."""
        embedding = lazy_import("dwave.embedding", "dwave-system")
        from dwave.embedding.chain_strength import uniform_torque_compensation

        chain_strength = float(uniform_torque_compensation(
            spin, emb, prefactor=self.chain_strength_prefactor)) if len(spin.quadratic) else 1.0
        _, adjacency = self._target()
        target = embedding.embed_bqm(spin, emb, adjacency, chain_strength=chain_strength)
        props = sampler.properties
        h_range = tuple(props.get("h_range", (-2.0, 2.0)))
        j_range = tuple(props.get("j_range", (-1.0, 1.0)))
        scale = float(target.normalize(bias_range=h_range, quadratic_range=j_range))
        return target, chain_strength, scale, h_range, j_range

    def _read(self, sampler, target, num_reads: int, seed: int | None,
              rng: np.random.Generator, deadline: float, mock: bool
              ) -> tuple[list, int, float]:
        """Anneal ``target`` in calls of ``reads_per_call`` reads until ``num_reads`` or the
        deadline: ``(samplesets, reads done, QPU access time in µs)``.

        Raises:
            BackendError: the sampler failed.
        """
        params = {"num_reads": 0, "annealing_time": self.annealing_time_us,
                  "auto_scale": False, "answer_mode": "raw"}
        per_call = self.reads_per_call or num_reads
        done, sets, qpu_access_us = 0, [], 0.0
        while done < num_reads:
            n = min(per_call, num_reads - done)
            params["num_reads"] = n
            if mock and seed is not None and hasattr(sampler, "substitute_kwargs"):
                sampler.substitute_kwargs["seed"] = int(rng.integers(2**31 - 1))
            with warnings.catch_warnings():
                # The mock warns about QPU parameters it accepts but does not emulate.
                warnings.simplefilter("ignore", UserWarning)
                try:
                    ss = sampler.sample(target, **params)
                    ss.resolve()
                except Exception as exc:
                    raise BackendError(f"qpu: sampling failed: {type(exc).__name__}: {exc}"
                                       ) from exc
            qpu_access_us += float(ss.info.get("timing", {}).get("qpu_access_time", 0.0))
            sets.append(ss)
            done += n
            if time.perf_counter() >= deadline:
                break
        return sets, done, qpu_access_us

    def sample(self, problem, *, time_limit_s, seed):
        deadline = time.perf_counter() + time_limit_s
        bqm = problem.bqm()
        ss, info = self.sample_bqm(bqm, num_reads=self.num_reads, seed=check_seed(seed),
                                   deadline=deadline)
        index = {v: k for k, v in enumerate(ss.variables)}
        cols = [index[a] for a in range(problem.num_variables)]
        return np.asarray(ss.record.sample, dtype=np.int8)[:, cols], info
