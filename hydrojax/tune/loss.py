"""The tuning loss: a batch of sine-with-dwell maneuvers as one differentiable function of the gains (SPEC §8).

Every maneuver of a batch is one :func:`hydrojax.simulate.trajectory` of the same scenario shape, differing in leaves
only (handwheel amplitude and direction, entry speed, the design's road friction), so the batch is a ``vmap`` and one
gradient step sees all of it. The FMVSS 126 pass/fail has no useful gradient (first-peak latch, thresholds), so the
loss uses smooth surrogates of it: a log-sum-exp peak of the reversed-direction yaw rate and softplus margins on the
yaw-rate ratios and on the lateral displacement. The running integrals come from the in-graph monitor
(:class:`hydrojax.fmvss126.ManeuverMonitor`, ``Trajectory.maneuver``: err2, beta2, mz2, speed_loss, and the linearly
interpolated r_1s, r_175s, y_bos, y_107 samples, all differentiable); the limits are :mod:`hydrojax.fmvss126`'s.
"""
from __future__ import annotations

import dataclasses
import functools
import itertools

import jax
import jax.numpy as jnp
import numpy as np

from .. import fmvss126 as fm
from ..configs import divides_second, option
from ..scenarios import MANEUVER_DRIVERS, sine_with_dwell
from ..simulate import Trajectory, trajectory
from ..units import DEG, KMH

__all__ = ["GainBox", "Maneuvers", "LossSpec", "RunSpec", "TERMS", "maneuver_grid", "maneuver_terms", "loss_one",
           "make_functions"]

# name -> (what it is, unit); the loss is sum_k weight_k * term_k, averaged over the maneuvers of a batch
TERMS = {
    "yaw_error": ("integral of (r_ref - r)^2", "rad^2/s"),
    "side_slip": ("integral of side-slip^2", "rad^2 s"),
    "yaw_moment": ("integral of Mz_cmd^2", "(kN m)^2 s"),
    "speed_loss": ("integral of max(v0 - v, 0)", "m"),
    "ratio_1s": (f"tau softplus((yaw ratio at COS+{fm.T_RATIO_1S:g} s - {fm.YAW_RATIO_1S_MAX:.2f} + margin)/tau), "
                 f"LSE peak", "-"),
    "ratio_175s": (f"tau softplus((yaw ratio at COS+{fm.T_RATIO_175S:g} s - {fm.YAW_RATIO_175S_MAX:.2f} + margin)/tau), "
                   f"LSE peak", "-"),
    "yaw_after_cos": ("integral of r^2 from COS to the end (logged samples): the yaw motion left after the steer", "rad^2/s"),
    "side_slip_peak": ("log-sum-exp peak of |side-slip| over the logged samples", "rad"),
    "displacement": (f"tau_y softplus((need + margin_y - displacement at BOS+{fm.DISPLACEMENT_DELAY_S} s)/tau_y), "
                     f"from {fm.DISPLACEMENT_FROM_A:.0f}A up", "m"),
}


@dataclasses.dataclass(frozen=True)
class GainBox:
    """The tuned parameters (dotted design paths) and their box. The optimiser works on an unbounded ``z``:
    ``g = lo + (hi - lo) sigmoid(z)``, in log space where ``log`` (``log g`` between ``log lo`` and ``log hi``),
    so gains stay positive and bounded whatever step Adam takes."""
    paths: tuple
    lo: tuple
    hi: tuple
    log: tuple

    def _bounds(self, dtype):
        lo, hi = np.asarray(self.lo, np.float64), np.asarray(self.hi, np.float64)
        lg = np.asarray(self.log, bool)
        a = np.where(lg, np.log(np.where(lg, lo, 1.0)), lo)
        b = np.where(lg, np.log(np.where(lg, hi, 1.0)), hi)
        return jnp.asarray(a, dtype), jnp.asarray(b, dtype), lg

    def from_unit(self, u, dtype=jnp.float32):
        """Gains at the unit-cube point ``u`` (0 = lo, 1 = hi, uniform in the log or linear coordinate)."""
        a, b, lg = self._bounds(dtype)
        x = a + (b - a) * u
        return jnp.where(jnp.asarray(lg), jnp.exp(x), x)

    def to_unit(self, gains, dtype=jnp.float32):
        a, b, lg = self._bounds(dtype)
        x = jnp.where(jnp.asarray(lg), jnp.log(jnp.maximum(gains, 1e-30)), gains)
        return (x - a) / (b - a)

    def from_z(self, z):
        return self.from_unit(jax.nn.sigmoid(z), z.dtype)

    def to_z(self, gains, dtype=jnp.float32):
        u = jnp.clip(self.to_unit(jnp.asarray(gains, dtype), dtype), 1e-4, 1.0 - 1e-4)
        return jnp.log(u) - jnp.log1p(-u)


@dataclasses.dataclass(frozen=True)
class Maneuvers:
    """A batch of sine-with-dwell runs (numpy arrays of one length K)."""
    amplitude_deg: np.ndarray
    direction: np.ndarray
    mu_road: np.ndarray
    speed_kmh: np.ndarray

    def __len__(self):
        return int(np.size(self.amplitude_deg))

    def leaves(self, dtype):
        """(steer amplitude rad (signed), mu_road, v0 m/s) as JAX arrays for the vmapped loss."""
        return (jnp.asarray(self.amplitude_deg * self.direction * DEG, dtype), jnp.asarray(self.mu_road, dtype),
                jnp.asarray(self.speed_kmh * KMH, dtype))

    def pad(self, n):
        """The first ``n`` runs, padded with copies of the last (a fixed batch shape: one compiled program)."""
        idx = np.minimum(np.arange(n), len(self) - 1)
        return Maneuvers(*(np.asarray(getattr(self, f.name))[idx] for f in dataclasses.fields(self)))

    def chunks(self, n):
        """Padded pieces of ``n`` runs and how many of each are real."""
        for s in range(0, len(self), n):
            part = Maneuvers(*(np.asarray(getattr(self, f.name))[s:s + n] for f in dataclasses.fields(self)))
            yield part.pad(n), len(part)

    def rows(self):
        return [dict(amplitude_deg=float(a), direction=float(d), mu_road=float(m), speed_kmh=float(v))
                for a, d, m, v in zip(self.amplitude_deg, self.direction, self.mu_road, self.speed_kmh)]


def maneuver_grid(amplitude_deg, direction=(1.0, -1.0), mu_road=(0.9,), speed_kmh=(80.0,)) -> Maneuvers:
    """Every combination of the lists (amplitude fastest)."""
    combos = list(itertools.product(speed_kmh, mu_road, direction, amplitude_deg))
    v, m, d, a = (np.array([c[i] for c in combos], np.float64) for i in range(4))
    return Maneuvers(amplitude_deg=a, direction=d, mu_road=m, speed_kmh=v)


_POSITIVE = (lambda v: v > 0.0, "a number > 0")


@dataclasses.dataclass(frozen=True)
class LossSpec:
    """``[loss]``: the widths of the smooth surrogates, and ``[loss.weights]`` the weights of the terms
    (``hydrojax.tune.loss.TERMS``); hashable (a static argument)."""
    weights: tuple = option((("yaw_error", 1.0), ("side_slip", 10.0)),
                            f"[loss.weights]: term = weight >= 0, at least one > 0 (terms: {', '.join(TERMS)})")
    tau_peak: float = option(0.02, "rad/s: log-sum-exp temperature of the soft peak (over-estimate <= tau log n)",
                             rule=_POSITIVE)
    tau_ratio: float = option(0.03, "softplus width of the yaw-ratio margins", rule=_POSITIVE)
    margin_ratio: float = option(0.05, "the margins start to bite this far below the limits (0.30, 0.15)", lo=0.0)
    tau_disp: float = option(0.05, "m: softplus width of the lateral-displacement margin", rule=_POSITIVE)
    margin_disp: float = option(0.1, "m: its margin", lo=0.0)
    peak_floor: float = option(0.05, "rad/s: the soft peak never divides by less", rule=_POSITIVE)
    tau_beta: float = option(0.005, "rad: log-sum-exp temperature of the side-slip peak", rule=_POSITIVE)
    cap: float = option(0.0, "robust loss per run, cap tanh(loss/cap): a spun-out run (chaotic, no gain in the box "
                             "recovers it) adds a near-constant instead of noise; 0: off", lo=0.0)

    @property
    def weight(self) -> dict:
        return dict(self.weights)


@dataclasses.dataclass(frozen=True)
class RunSpec:
    """``[run]``: static settings of the simulated maneuvers (one compiled program per RunSpec and batch shape)."""
    dt: float = option(0.01, "the step", lo=1e-4, hi=0.05, unit="s",
                       rule=(divides_second, "a step that divides one second"))
    log_every: float = option(0.05, "the log interval (a multiple of dt that divides one second)", hi=1.0, unit="s")
    after_cos_s: float = option(2.0, "the run's length after the completion of steer (at least 1.75 s + two log "
                                     "intervals, so the COS + 1.75 s sample is logged)", hi=30.0, unit="s")
    lead_s: float = option(1.0, "straight running before the steer", lo=0.2, hi=5.0, unit="s")
    driver: str = option("coast", "coast (FMVSS 126 S7.9: the steer starts coasting), hold (the paper's) or speed_pi",
                         choices=MANEUVER_DRIVERS)
    soc0: float = option(0.6, "the accumulator's starting state of charge", lo=0.0, hi=1.0)
    reference_deg: float = option(28.5, "A, the handwheel angle of 0.3 g in the slowly increasing steer (deg), when "
                                        "not identified", lo=1.0, hi=100.0)
    dtype: str = option("float32", "the floating-point type", choices=("float32", "float64"))
    checkpoint: bool = option(True, "rematerialise each block in reverse mode (gradient memory grows with blocks, not "
                                    "steps)")

    def scenario(self):
        return sine_with_dwell(40.0, 1.0, soc0=self.soc0, lead_s=self.lead_s, after_cos_s=self.after_cos_s,
                               driver=self.driver, reference_deg=self.reference_deg)


def _softplus_margin(x, tau):
    return tau * jax.nn.softplus(x / tau)


def maneuver_terms(out: Trajectory, logs, run: RunSpec, spec: LossSpec, reference_rad):
    """The loss terms of one maneuver (a dict of scalars, :data:`TERMS`) plus the smooth criteria it uses."""
    m = out.maneuver
    direction = jnp.where(out.steer_amp >= 0.0, 1.0, -1.0)
    n = logs.yaw_rate.shape[0]
    t = (np.arange(n) + 1) * run.log_every                         # block-end times of the logs (static)
    t_rev = run.lead_s + fm.T_REVERSAL
    t_1 = run.lead_s + fm.T_COS + fm.T_RATIO_1S
    window = jnp.asarray((t >= t_rev - 1e-9) & (t <= t_1 + 1e-9))
    s = -direction * logs.yaw_rate                                 # > 0 in the reversed direction
    tp = spec.tau_peak
    peak = tp * jax.nn.logsumexp(jnp.where(window, s / tp, -jnp.inf))
    peak = jnp.maximum(peak, spec.peak_floor)
    ratio_1s = -direction * m.r_1s / peak                          # signed, as fmvss126.yaw_ratios
    ratio_175s = -direction * m.r_175s / peak
    disp = direction * (m.y_107 - m.y_bos)
    need = fm.displacement_needed(out.gvwr, jnp)
    amp = jnp.abs(out.steer_amp)
    disp_rule = jnp.where(jnp.isfinite(reference_rad) & (amp >= fm.DISPLACEMENT_FROM_A * reference_rad - 1e-6), 1.0,
                          0.0)
    after = jnp.asarray(t > run.lead_s + fm.T_COS)
    yaw_after = jnp.sum(jnp.where(after, logs.yaw_rate ** 2, 0.0)) * run.log_every
    beta = logs.side_slip
    beta_peak = spec.tau_beta * jax.nn.logsumexp(jnp.sqrt(beta * beta + 1e-8) / spec.tau_beta)
    terms = dict(
        yaw_after_cos=yaw_after, side_slip_peak=beta_peak, yaw_error=m.err2, side_slip=m.beta2, yaw_moment=m.mz2 * 1e-6, speed_loss=m.speed_loss,
        ratio_1s=_softplus_margin(ratio_1s - fm.YAW_RATIO_1S_MAX + spec.margin_ratio, spec.tau_ratio),
        ratio_175s=_softplus_margin(ratio_175s - fm.YAW_RATIO_175S_MAX + spec.margin_ratio, spec.tau_ratio),
        displacement=disp_rule * _softplus_margin(need + spec.margin_disp - disp, spec.tau_disp))
    soft = dict(peak=peak, ratio_1s=ratio_1s, ratio_175s=ratio_175s, displacement=disp)
    return terms, soft


LOGGED = ("yaw_rate", "yaw_ref", "side_slip", "mz_cmd", "y", "speed")


def loss_one(gains, design, reference_rad, leaves, *, box: GainBox, run: RunSpec, spec: LossSpec):
    """Loss of one maneuver (``leaves`` = signed steer amplitude rad, mu_road, v0 m/s) of one resolved design at
    ``gains`` (P,); ``reference_rad`` is the design's A (the 5A displacement rule). Returns ``(loss, aux)``: aux
    holds the terms, the smooth criteria, the run's :class:`hydrojax.simulate.Trajectory` (its in-graph FMVSS
    monitor gives the exact criteria, as simulate reports them) and the logged responses."""
    steer, mu, v0 = leaves
    dtype = jnp.dtype(run.dtype)
    updates = {p: gains[i] for i, p in enumerate(box.paths)}
    updates["vehicle.tire.mu_road"] = mu
    d = design.replace(**updates)
    sc = run.scenario().replace(steer_amplitude=steer, v0=v0, reference_amplitude=reference_rad)
    out, logs = trajectory(sc, d, dt=run.dt, log_every=run.log_every, dtype=dtype, checkpoint=run.checkpoint)
    terms, soft = maneuver_terms(out, logs, run, spec, jnp.asarray(reference_rad, dtype))
    w = spec.weight
    loss = sum(w.get(k, 0.0) * v for k, v in terms.items())
    if spec.cap > 0.0:
        loss = spec.cap * jnp.tanh(loss / spec.cap)
    aux = dict(terms=terms, soft=soft, result=out, logs={k: getattr(logs, k) for k in LOGGED})
    return loss, aux


@functools.lru_cache(maxsize=16)
def make_functions(box: GainBox, run: RunSpec, spec: LossSpec):
    """Cached per (box, run, spec), so every Tuner of one setting shares the compiled programs.

    ``(forward, gradient)``, both jitted and vmapped over designs (leading axis D) and maneuvers (K):

    ``forward(gains (D, P), designs, reference_rad (D,), leaves (K,)) -> (loss (D, K), aux)``;
    ``gradient(...) -> (loss (D, K), grads (D, K, P), aux)``: per-maneuver gradients w.r.t. the gains, so a
    non-finite gradient is found per run (their mean is the batch gradient)."""
    one = functools.partial(loss_one, box=box, run=run, spec=spec)
    per_man = jax.vmap(one, in_axes=(None, None, None, 0))
    fwd = jax.jit(jax.vmap(per_man, in_axes=(0, 0, 0, None)))
    per_run = jax.vmap(jax.vmap(one, in_axes=(0, None, None, 0)), in_axes=(0, 0, 0, None))   # gains (D, K, P)

    def total(g_runs, d, ref, lv):
        loss, aux = per_run(g_runs, d, ref, lv)
        return loss.sum(), (loss, aux)

    def grad(g, d, ref, lv):
        # Every run its own copy of its design's gains, and the gradient of the sum of the independent runs'
        # losses: each copy's gradient is its run's, exactly, and reverse mode differentiates the batched program
        # (a vmap of per-run gradients makes JAX batch the transposed scans: 28 s of tracing against 18 s for the
        # smoke config's batch, measured).
        g_runs = jnp.broadcast_to(g[:, None, :], (g.shape[0], lv[0].shape[0], g.shape[1]))
        gr, (loss, aux) = jax.grad(total, has_aux=True)(g_runs, d, ref, lv)
        return loss, gr, aux

    return fwd, jax.jit(grad)
