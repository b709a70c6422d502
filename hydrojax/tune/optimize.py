"""Gradient descent on the gains (optax) for a batch of designs at once, and the random search it is compared with.

The optimiser state of every design is one slice of a batched pytree: a step is ``vmap`` over designs of (batch
gradient -> per-run clipping -> optax update), so D designs cost one compiled program and one call per iteration.
A design that has stopped (no relative improvement of its best loss over ``patience`` iterations) keeps its point;
the loop ends when every design has stopped or at ``max_iter``. The returned gains are each design's best seen.
"""
from __future__ import annotations

import dataclasses
import functools
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from ..configs import option
from ..numerics import cast_floats
from .loss import GainBox, LossSpec, Maneuvers, RunSpec, make_functions

__all__ = ["OptimSpec", "Tuner", "TuneResult", "SearchResult"]


@dataclasses.dataclass(frozen=True)
class OptimSpec:
    """``[optimizer]``: the gradient descent on the gains (in z, the sigmoid coordinate of their box)."""
    method: str = option("adam", "adam, or sgd (with momentum 0.9)", choices=("adam", "sgd"))
    learning_rate: float = option(0.1, "in z", lo=1e-6, hi=10.0)
    max_iter: int = option(40, "iterations at most", lo=1)
    rtol: float = option(1e-3, "stop when the best loss improved by less than rtol (relative) ...", lo=0.0, hi=1.0)
    patience: int = option(5, "... over the last patience iterations", lo=1)
    clip: float = option(1.0, "bound on each run's gradient norm in z (spinning runs give huge gradients); 0: off",
                         lo=0.0)
    seed: int = option(0, "the seed of the jitter and the screen", lo=0)
    init_jitter: float = option(0.0, "std of a seeded perturbation of the start point in z", lo=0.0, hi=10.0)
    screen: int = option(0, "forward-evaluate this many seeded Latin-hypercube points of the box first and start "
                            "from the best of them and the design's own gains (0: from the latter)", lo=0)


def _optimizer(opt: OptimSpec):
    if opt.method == "adam":
        return optax.adam(opt.learning_rate)
    if opt.method == "sgd":
        return optax.sgd(opt.learning_rate, momentum=0.9)
    raise ValueError(f"optimizer.method = {opt.method!r}: expected 'adam' or 'sgd'")


@dataclasses.dataclass
class TuneResult:
    gains0: np.ndarray           # (D, P) start
    gains: np.ndarray            # (D, P) best seen
    loss: np.ndarray             # (n_iter, D) batch loss at each iterate (NaN once a design has stopped)
    grad_norm: np.ndarray        # (n_iter, D) norm of the (clipped) batch gradient in z
    gains_path: np.ndarray       # (n_iter, D, P)
    nonfinite: np.ndarray        # (n_iter, D) runs whose gradient was not finite (dropped from the step)
    clipped: np.ndarray          # (n_iter, D) runs whose gradient was clipped
    step_s: np.ndarray           # (n_iter,) wall time of each step (the first includes compilation)
    start: np.ndarray            # (D, P) where the descent started (gains0, or the best screened point)
    screen_loss: np.ndarray      # (screen + 1, D) losses of the design's own gains and of the screened points
    screen_s: float              # wall time of the screening
    stopped_at: np.ndarray       # (D,) iteration at which each design stopped (n_iter: max_iter reached)
    best_iter: np.ndarray        # (D,)


@dataclasses.dataclass
class SearchResult:
    gains: np.ndarray            # (D, P) best
    loss: np.ndarray             # (budget, D) loss of each sample
    best_so_far: np.ndarray      # (budget, D)
    call_s: np.ndarray           # (budget,) wall time of each batch evaluation


def _at_precision(fn, x64: bool):
    """``fn`` called in JAX's 64-bit mode or not, as the run's dtype asks (as a sweep runs its chunks): a float32
    tuning is then one program whoever calls it (the command, a sweep's per-design tuning, a test suite that enables
    float64)."""
    @functools.wraps(fn)
    def call(*args):
        with jax.enable_x64(x64):
            return fn(*args)
    return call


class Tuner:
    """The compiled forward and gradient of a tuning batch, for designs stacked along a leading axis (D).

    ``designs``: a stacked, resolved Design batch; ``reference_deg``: each design's A (D,); ``maneuvers``: the
    tuning batch (K runs)."""

    def __init__(self, box: GainBox, run: RunSpec, spec: LossSpec, opt: OptimSpec = OptimSpec()):
        self.box, self.run, self.spec, self.opt = box, run, spec, opt
        self.dtype = jnp.dtype(run.dtype)
        at_precision = functools.partial(_at_precision, x64=self.dtype == jnp.float64)
        self.forward, self.gradient = map(at_precision, make_functions(box, run, spec))
        self.tx = _optimizer(opt)
        self._update = at_precision(jax.jit(jax.vmap(self._update_one)))
        self.sim_counts = dict(forward_runs=0, gradient_runs=0)

    # -- one design's update from its per-run losses and gradients (vmapped over designs)
    def _update_one(self, z, state, loss_k, grad_k, done):
        _, dg_dz = jax.jvp(self.box.from_z, (z,), (jnp.ones_like(z),))        # diagonal: elementwise map
        gz = grad_k * dg_dz
        ok = jnp.all(jnp.isfinite(gz), axis=-1) & jnp.isfinite(loss_k)
        gz = jnp.where(ok[:, None], gz, 0.0)
        norm = jnp.sqrt(jnp.sum(gz * gz, axis=-1))
        clipped = jnp.zeros((), jnp.int32)
        if self.opt.clip > 0.0:            # per run: one spinning run must not steer the whole step
            gz = gz * jnp.minimum(1.0, self.opt.clip / jnp.maximum(norm, 1e-30))[:, None]
            clipped = jnp.sum(norm > self.opt.clip)
        n_ok = jnp.maximum(jnp.sum(ok), 1)
        g = jnp.sum(gz, axis=0) / n_ok
        loss = jnp.sum(jnp.where(ok, loss_k, 0.0)) / n_ok
        updates, new_state = self.tx.update(g, state, z)
        keep = done > 0.5
        z_new = jnp.where(keep, z, optax.apply_updates(z, updates))
        new_state = jax.tree_util.tree_map(lambda a, b: jnp.where(keep, a, b), state, new_state)
        info = dict(loss=loss, grad_norm=jnp.sqrt(jnp.sum(g * g)), nonfinite=jnp.sum(~ok), clipped=clipped)
        return z_new, new_state, info

    def _inputs(self, designs, reference_deg, maneuvers: Maneuvers):
        ref = jnp.asarray(np.radians(np.asarray(reference_deg, np.float64)), self.dtype)
        # the designs at the run's dtype, as the run casts them anyway: designs built where float64 is enabled then
        # give the same program as a sweep's float32 ones
        return cast_floats(designs, self.dtype), ref, maneuvers.leaves(self.dtype)

    def evaluate(self, gains, designs, reference_deg, maneuvers: Maneuvers):
        """Forward runs of every design at its gains (D, P) on ``maneuvers``: ``(loss (D, K), aux)`` (numpy)."""
        d, ref, lv = self._inputs(designs, reference_deg, maneuvers)
        loss, aux = self.forward(jnp.asarray(gains, self.dtype), d, ref, lv)
        self.sim_counts["forward_runs"] += int(loss.size)
        return np.asarray(loss), jax.tree_util.tree_map(np.asarray, aux)

    def gradients(self, gains, designs, reference_deg, maneuvers: Maneuvers):
        """Per-run losses and gradients w.r.t. the gains: ``(loss (D, K), grads (D, K, P), aux)`` (numpy)."""
        d, ref, lv = self._inputs(designs, reference_deg, maneuvers)
        loss, grads, aux = self.gradient(jnp.asarray(gains, self.dtype), d, ref, lv)
        self.sim_counts["gradient_runs"] += int(loss.size)
        return np.asarray(loss), np.asarray(grads), jax.tree_util.tree_map(np.asarray, aux)

    def tune(self, designs, reference_deg, maneuvers: Maneuvers, gains0, log=sys.stderr) -> TuneResult:
        """Gradient descent from ``gains0`` (D, P); one progress line per iteration on ``log`` (None: quiet)."""
        opt = self.opt
        gains0 = np.asarray(gains0, np.float64)
        n_d = gains0.shape[0]
        d, ref, lv = self._inputs(designs, reference_deg, maneuvers)
        start, screen_loss, screen_s = self._screen(gains0, d, ref, lv, log)
        z = self.box.to_z(start, self.dtype)
        if opt.init_jitter > 0.0:
            z = z + opt.init_jitter * jax.random.normal(jax.random.PRNGKey(opt.seed), z.shape, self.dtype)
        state = jax.vmap(self.tx.init)(z)
        done = np.zeros(n_d, bool)
        stopped_at = np.full(n_d, -1)
        rec = dict(loss=[], grad_norm=[], gains=[], nonfinite=[], clipped=[], step_s=[])
        best = np.full(n_d, np.inf)
        best_z = np.asarray(z)
        best_iter = np.zeros(n_d, int)
        best_hist = []
        t_start = time.perf_counter()
        for it in range(opt.max_iter):
            t0 = time.perf_counter()
            gains_now = np.asarray(self.box.from_z(z), np.float64)
            loss_k, grad_k, _ = self.gradient(self.box.from_z(z), d, ref, lv)
            z_new, state, info = self._update(z, state, loss_k, grad_k, jnp.asarray(done, self.dtype))
            info = jax.tree_util.tree_map(np.asarray, info)
            dt_step = time.perf_counter() - t0
            self.sim_counts["gradient_runs"] += int(n_d * len(maneuvers))
            loss = np.where(done, np.nan, info["loss"].astype(np.float64))    # a stopped design is not recorded
            better = (loss < best) & ~done
            best = np.where(better, loss, best)
            best_z = np.where(better[:, None], np.asarray(z), best_z)
            best_iter = np.where(better, it, best_iter)
            best_hist.append(best.copy())
            for k, v in (("loss", loss), ("grad_norm", info["grad_norm"]), ("gains", gains_now),
                         ("nonfinite", info["nonfinite"]), ("clipped", info["clipped"]), ("step_s", dt_step)):
                rec[k].append(v)
            if log is not None:
                g_txt = "; ".join(" ".join(f"{p.split('.')[-1]}={x:.4g}" for p, x in zip(self.box.paths, row))
                                  for row in gains_now)
                print(f"iter {it:3d}  loss {' '.join(f'{x:.5g}' for x in loss)}  |grad| "
                      f"{' '.join(f'{x:.3g}' for x in info['grad_norm'])}  {g_txt}  "
                      f"step {dt_step:.2f} s  elapsed {time.perf_counter() - t_start:.1f} s"
                      + (f"  nonfinite {info['nonfinite'].tolist()}" if info["nonfinite"].any() else ""),
                      file=log, flush=True)
            if it >= opt.patience:
                ref_best = best_hist[it - opt.patience]
                stall = (ref_best - best) <= opt.rtol * np.abs(ref_best)
                newly = stall & ~done
                stopped_at = np.where(newly, it, stopped_at)
                done = done | stall
            z = z_new
            if done.all():
                break
        n_iter = len(rec["loss"])
        stopped_at = np.where(stopped_at < 0, n_iter, stopped_at)
        return TuneResult(gains0=gains0, gains=np.asarray(self.box.from_z(jnp.asarray(best_z)), np.float64),
                          loss=np.array(rec["loss"]), grad_norm=np.array(rec["grad_norm"]),
                          gains_path=np.array(rec["gains"]), nonfinite=np.array(rec["nonfinite"]),
                          clipped=np.array(rec["clipped"]), step_s=np.array(rec["step_s"]), stopped_at=stopped_at,
                          best_iter=best_iter, start=start, screen_loss=screen_loss, screen_s=screen_s)

    def _screen(self, gains0, d, ref, lv, log):
        """The start point of each design: its own gains, or the best of them and ``opt.screen`` seeded LHS points
        (forward runs only)."""
        n = self.opt.screen
        if n == 0:
            return gains0, np.zeros((0, gains0.shape[0])), 0.0
        rng = np.random.default_rng(self.opt.seed)
        n_d, n_p = gains0.shape
        t0 = time.perf_counter()
        from scipy.stats import qmc  # heavy: scipy.stats only for a screen (importing hydrojax.tune stays without it)
        lhs = qmc.LatinHypercube(d=n_p, rng=rng).random(n)
        cands, losses = [gains0], []
        for i in range(n + 1):
            if i > 0:          # the same points for every design
                u = jnp.asarray(np.tile(lhs[i - 1], (n_d, 1)), self.dtype)
                cands.append(np.asarray(self.box.from_unit(u, self.dtype), np.float64))
            loss, _ = self.forward(jnp.asarray(cands[i], self.dtype), d, ref, lv)
            loss = np.asarray(loss, np.float64)
            self.sim_counts["forward_runs"] += int(loss.size)
            losses.append(np.where(np.isfinite(loss), loss, np.inf).mean(axis=1))
        losses = np.array(losses)
        best = np.argmin(losses, axis=0)
        start = np.array([cands[j][k] for k, j in enumerate(best)])
        if log is not None:
            print(f"screened {n} points: start loss {' '.join(f'{x:.5g}' for x in losses.min(0))} (own gains "
                  f"{' '.join(f'{x:.5g}' for x in losses[0])})", file=log, flush=True)
        return start, losses, time.perf_counter() - t0

    def random_search(self, designs, reference_deg, maneuvers: Maneuvers, budget: int, seed: int = 0,
                      log=sys.stderr) -> SearchResult:
        """``budget`` forward evaluations of the tuning batch per design, at points drawn uniformly (seeded) in the
        same box and coordinate (log or linear) the optimiser moves in."""
        rng = np.random.default_rng(seed)
        n_d = batch_leading(designs)
        d, ref, lv = self._inputs(designs, reference_deg, maneuvers)
        losses, calls, samples = [], [], []
        for i in range(budget):
            g = self.box.from_unit(jnp.asarray(rng.random((n_d, len(self.box.paths))), self.dtype), self.dtype)
            t0 = time.perf_counter()
            loss, _ = self.forward(g, d, ref, lv)
            loss = np.asarray(loss, np.float64)
            calls.append(time.perf_counter() - t0)
            self.sim_counts["forward_runs"] += int(loss.size)
            losses.append(np.where(np.isfinite(loss), loss, np.inf).mean(axis=1))
            samples.append(np.asarray(g, np.float64))
            if log is not None and (i + 1) % max(1, budget // 8) == 0:
                print(f"random search {i + 1}/{budget}: best {' '.join(f'{x:.5g}' for x in np.min(losses, 0))}",
                      file=log, flush=True)
        losses = np.array(losses)
        idx = np.argmin(losses, axis=0)
        gains = np.array([samples[j][k] for k, j in enumerate(idx)])
        return SearchResult(gains=gains, loss=losses, best_so_far=np.minimum.accumulate(losses, axis=0),
                            call_s=np.array(calls))


def batch_leading(designs) -> int:
    return int(np.shape(designs.vehicle.chassis.mass)[0])
