"""``da``: a Digital-Annealer-style sampler of the QUBO, written in numpy.

What follows Aramon et al. 2019 ("Physics-inspired optimization for quadratic unconstrained
problems using a Digital Annealer", Frontiers in Physics 7:48):

* **Parallel trial.** Every step evaluates *all* candidate moves of a replica at once, accepts
  each independently with the Metropolis probability min(1, exp(−β(ΔE − E_off))), and applies
  one of the accepted moves chosen uniformly at random. A move is accepted iff
  β(ΔE − E_off) < e with e ~ Exp(1) (the same as u < exp(−β(ΔE − E_off)), u uniform); one
  uniform integer then picks among the accepted moves. Moves with β(ΔE − E_off) > 17
  (probability < 4·10⁻⁸, below the resolution of a float32 uniform) are rejected without
  drawing.
* **Dynamic offset.** When a step accepts no move, the energy offset E_off grows by
  ``offset_increment``, which raises every acceptance probability; it is reset to 0 after an
  accepted move (the paper's escape from local minima).
* **Local fields.** Each replica keeps the local field of every variable, so ΔE of every move
  costs O(1), and an accepted move updates the fields with one precomputed sparse row.
* **Parallel tempering** (the paper's PT-DA, default ``mode="pt"``): each run holds
  ``num_temperatures`` replicas on a geometric β ladder and, every step, proposes exchanges
  between neighbouring levels (even pairs on even steps, odd pairs on odd steps), accepted
  with min(1, exp((β_l − β_{l+1})(E_l − E_{l+1}))). ``mode="anneal"`` is the paper's plain
  annealing mode with a geometric β schedule. Runs and their replicas are vectorised over one
  leading axis and all draw from one seeded ``numpy.random.Generator``.

What differs:

* **Moves are one-hot preserving.** The paper (and the first-generation hardware) flips single
  bits. Here a move is "AGV i switches from its current candidate μ to candidate ν" — a pair
  flip that keeps Σ_μ q_iμ = 1, much like the "1-way 1-hot" constraint mode of Fujitsu's
  second-generation DA. Replicas start from everyone holding (feasible) and never leave the
  one-hot manifold, so the λ1 terms are constant there and only progress and collision terms
  (λ2) drive the search; within-group couplings drop out of the fields (they add 0 on the
  manifold). Energies are those of :meth:`RouteProblem.bqm` throughout.
* **One accepted move per conflict component per step** (``moves="component"``, default).
  No QUBO term couples two components, so this is exactly one independent DA run per
  component, all stepping at once; the hardware accepts one flip per step for the whole
  problem (``moves="one"`` does that). With 150 AGVs the hardware rule moves a given 12-AGV
  component about once in 12 steps, so the steps needed grow with the fleet; per-component
  trials make them depend on the largest component only. Replica exchange is likewise
  decided per component.
* **Best state per component.** Each run returns, per component, the lowest-energy state any
  of its replicas visited (the hardware returns the best state of the run). Components being
  independent, their union is a state whose energy is the sum of those minima.
* Fields are float32 by default (the hardware uses integers); the returned samples are
  re-scored exactly by the shared decoder.
* The temperature range comes from the progress weights (see :class:`DigitalAnnealerBackend`)
  rather than being hand-tuned per instance.

Why PT is the default: on 150-AGV instances some components have two basins (one queue or the
other goes first) split by a barrier of about 9 progress units; plain annealing picks a basin
almost at random (P0 of one such 8-AGV component, 256 runs: 0.56 after 1000 steps, 0.95 after
5000), while PT with 8 levels reaches it in 100 steps (0.99) and 200 steps (1.0).
"""

from __future__ import annotations

import math
import time

import numpy as np

from .base import QuboBackend, check_seed
from .da_replicas import GroupedQubo, Replicas, pt_ladder, replica_exchange


def _positive_int(name: str, val) -> int:
    if isinstance(val, bool) or not isinstance(val, (int, np.integer)) or val < 1:
        raise ValueError(f"da: {name} must be an integer >= 1, got {val!r}")
    return int(val)


class DigitalAnnealerBackend(QuboBackend):
    """Parallel-trial annealing with a dynamic offset, many replicas at once (numpy only).

    Args:
        num_replicas: independent runs; each gives one sample. A run holds
            ``num_temperatures`` replicas in ``mode="pt"`` and one in ``mode="anneal"``.
        num_steps: trial steps per run (each step evaluates every move of every replica).
            Default: ``steps_per_agv`` × AGVs of the largest segment (the largest conflict
            component, or the whole fleet with ``moves="one"``), at least ``min_steps``.
        steps_per_agv, min_steps: the default step count.
        mode: ``"pt"`` (parallel tempering, PT-DA) or ``"anneal"`` (geometric β schedule).
        num_temperatures: levels of the PT ladder.
        moves: ``"component"`` (one accepted move per conflict component per step) or
            ``"one"`` (one per replica per step, as the hardware does).
        beta_range: (β_start, β_end) in 1/energy units: the ends of the annealing schedule or
            of the PT ladder. Default from the progress weights: β_start = 1.5 / w_max (an
            uphill move of the largest progress weight is accepted with e^−1.5 ≈ 0.22) and
            β_end = ln(100·m) / g, m the moves tried per segment and step, g the smallest
            weight gap (an uphill move of g is accepted in about 1 step of 100).
        offset_increment: E_off growth per step with no accepted move; default g / 4.
        dtype: float dtype of the fields ("float32" or "float64").
        check_every: steps between time-limit checks (the run stops early at the limit and
            returns the best states found so far).
    """

    requires = None

    def __init__(self, num_replicas: int = 16, num_steps: int | None = None,
                 steps_per_agv: int = 8, min_steps: int = 100, mode: str = "pt",
                 num_temperatures: int = 8, moves: str = "component",
                 beta_range: tuple[float, float] | None = None,
                 offset_increment: float | None = None, dtype: str = "float32",
                 check_every: int = 10):
        super().__init__()
        if mode not in ("anneal", "pt"):
            raise ValueError(f"da: mode must be 'anneal' or 'pt', got {mode!r}")
        self.mode = mode
        self.num_temperatures = _positive_int("num_temperatures", num_temperatures)
        self.num_replicas = _positive_int("num_replicas", num_replicas)
        self.num_steps = None if num_steps is None else _positive_int("num_steps", num_steps)
        self.steps_per_agv = _positive_int("steps_per_agv", steps_per_agv)
        self.min_steps = _positive_int("min_steps", min_steps)
        self.check_every = _positive_int("check_every", check_every)
        if moves not in ("component", "one"):
            raise ValueError(f"da: moves must be 'component' or 'one', got {moves!r}")
        self.moves = moves
        if beta_range is not None:
            b0, b1 = (float(b) for b in beta_range)
            if not (0 < b0 <= b1 and math.isfinite(b1)):
                raise ValueError(f"da: beta_range must be 0 < start <= end, got {beta_range!r}")
            beta_range = (b0, b1)
        self.beta_range = beta_range
        if offset_increment is not None and not (float(offset_increment) >= 0):
            raise ValueError(f"da: offset_increment must be >= 0, got {offset_increment!r}")
        self.offset_increment = offset_increment
        if dtype not in ("float32", "float64"):
            raise ValueError(f"da: dtype must be 'float32' or 'float64', got {dtype!r}")
        self.dtype = np.dtype(dtype)

    # -- schedule ------------------------------------------------------------------------------

    @staticmethod
    def weight_scales(problem) -> tuple[float, float]:
        """(w_max, g): the largest progress weight and the smallest positive weight gap within
        one AGV's candidates (1.0 where there is none)."""
        w = problem.weights.astype(float)
        order = np.lexsort((w, problem.cand_agv))
        ws, gs = w[order], problem.cand_agv[order]
        d = np.diff(ws)
        d = d[(gs[1:] == gs[:-1]) & (d > 1e-12)]
        g = float(d.min()) if len(d) else 1.0
        return max(float(w.max()) if len(w) else 0.0, g), g

    def schedule(self, problem, largest_segment_agvs: int) -> tuple[float, float, float, int]:
        """(β_start, β_end, offset_increment, num_steps) for ``problem``."""
        wmax, g = self.weight_scales(problem)
        moves = largest_segment_agvs * max(1, int(np.diff(problem.agv_ptr).max()) - 1)
        if self.beta_range is None:
            b0 = 1.5 / wmax
            b1 = max(b0, math.log(100.0 * max(moves, 1)) / g)
        else:
            b0, b1 = self.beta_range
        inc = g / 4.0 if self.offset_increment is None else float(self.offset_increment)
        steps = self.num_steps or max(self.min_steps, self.steps_per_agv * largest_segment_agvs)
        return b0, b1, inc, steps

    # -- sampling ------------------------------------------------------------------------------

    def sample(self, problem, *, time_limit_s, seed):
        t_end = time.perf_counter() + time_limit_s
        rng = np.random.default_rng(check_seed(seed))
        dt = self.dtype
        m = GroupedQubo(problem, dt, self.moves == "component")
        S = len(m.seg_agv_start)
        b0, b1, inc, steps = self.schedule(problem, int(m.seg_agv_len.max()))
        Q = self.num_replicas  # runs, one sample each
        L = self.num_temperatures if self.mode == "pt" else 1
        R = Q * L  # replicas held at once
        if self.mode == "pt":
            ladder, lev, beta_rs = pt_ladder(b0, b1, Q, L, S)
            betas = None
        else:
            betas = np.geomspace(b0, b1, steps) if steps > 1 else np.array([b1])
        replicas = Replicas(m, problem, R, dt)
        accepted_total = 0
        swaps = 0
        done = 0
        for s in range(steps):
            if betas is not None:
                beta_agv = dt.type(betas[s])
            else:
                beta_agv = beta_rs[:, m.seg_of_agv, None].astype(dt)  # (R, n, 1)
            accepted_total += replicas.trial(beta_agv, inc, rng)
            if betas is None and L > 1:
                # Replica exchange between neighbouring levels, per run and segment.
                swaps += replica_exchange(replicas.E, lev, beta_rs, ladder, s, rng)
            done = s + 1
            if done % self.check_every == 0 and time.perf_counter() >= t_end:
                break
        # Per run and segment, the best state any of its replicas visited.
        X = replicas.best_samples(Q, L)
        info = {
            "mode": self.mode,
            "num_replicas": Q,
            "num_temperatures": L,
            "num_steps": steps,
            "steps_done": done,
            "stopped_by_time": done < steps,
            "segments": S,
            "moves": self.moves,
            "beta_range": (float(b0), float(b1)),
            "offset_increment": float(inc),
            "acceptance_rate": accepted_total / max(1, done * R * S),
        }
        if self.mode == "pt":
            info["swap_rate"] = swaps / max(1, done * Q * S * (L - 1) / 2)
        return X, info
