"""Cost of one vehicle step: XLA flop count and measured time per design-step, full 7-DOF and straight-line steps.

Usage: ``python -m hydrojax.bench.vehicle [--batch 1024] [--steps 500] [--dtype float32|float64] [--out FILE]``.
A benchmark, not a test: it prints a markdown table (and writes it to ``--out`` when given).
"""
from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

from .. import vehicle as V
from ..devices import use_host_devices
from ..fileio import write_atomic
from ..numerics import cast_floats


def _flops(fn, *args):
    ca = jax.jit(fn).lower(*args).compile().cost_analysis()
    if isinstance(ca, (list, tuple)):
        ca = ca[0] if ca else {}
    return float((ca or {}).get("flops", float("nan"))), float((ca or {}).get("transcendentals", float("nan")))


def bench(batch=1024, steps=500, dtype="float32", repeats=3):
    dt = V.DEFAULT_DT
    dtype = jnp.dtype(dtype)
    base = V.prepare(V.vehicle_params())
    masses = np.linspace(3000.0, 4200.0, batch)
    designs = jax.vmap(lambda m: V.prepare(V.vehicle_params(mass=m)))(jnp.asarray(masses))
    designs = cast_floats(designs, dtype)
    one = cast_floats(base, dtype)

    s_full = cast_floats(V.initial_state(base, 22.0), dtype)
    u_full = cast_floats(V.VehicleInputs(steer=0.02, t_pm=jnp.full(4, 30.0), brake=jnp.zeros(4)), dtype)
    s_str = cast_floats(V.initial_state_straight(base, 22.0), dtype)
    u_str = cast_floats(V.StraightInputs(t_pm=jnp.full(2, 30.0), brake=jnp.zeros(2)), dtype)

    rows = []
    for name, step, s0, u in (("full 7-DOF", V.vehicle_step, s_full, u_full),
                              ("straight (reduced)", V.vehicle_step_straight, s_str, u_str)):
        flops, trans = _flops(lambda p, s, uu: step(p, s, uu, dt), one, s0, u)

        def run(ps, s_init):
            def body(s, _):
                s2, o = jax.vmap(lambda p, ss: step(p, ss, u, dt))(ps, s)
                return s2, o.p_slip
            s_end, ps_ = jax.lax.scan(body, s_init, None, length=steps)
            return s_end, jnp.sum(ps_, axis=0)
        s_b = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (batch,) + jnp.shape(x)), s0)
        f = jax.jit(run)
        jax.block_until_ready(f(designs, s_b))                    # compile + warm up
        best = float("inf")
        for _ in range(repeats):
            t0 = time.perf_counter()
            jax.block_until_ready(f(designs, s_b))
            best = min(best, time.perf_counter() - t0)
        rows.append((name, flops, trans, 1e9 * best / (batch * steps)))
    return rows, dict(batch=batch, steps=steps, dtype=str(dtype), device=str(jax.devices()[0]),
                      backend=jax.default_backend())


def table(rows, info) -> str:
    lines = [f"Vehicle step cost ({info['backend']}: {info['device']}; {info['dtype']}; batch {info['batch']}, "
             f"{info['steps']} steps in one scan; dt = {V.DEFAULT_DT} s)", "",
             "| step | XLA flops / design-step | transcendentals | ns / design-step |", "|---|---|---|---|"]
    for name, flops, trans, ns in rows:
        lines.append(f"| {name} | {flops:.0f} | {trans:.0f} | {ns:.1f} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    use_host_devices()            # batches split over the CPU cores, as the sweep runs them
    ap = argparse.ArgumentParser(prog="python -m hydrojax.bench.vehicle", description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=1024)
    ap.add_argument("--steps", type=int, default=500)
    ap.add_argument("--dtype", default="float32", choices=("float32", "float64"))
    ap.add_argument("--out", default=None, help="also write the table to this markdown file")
    args = ap.parse_args(argv)
    if args.dtype == "float64":
        jax.config.update("jax_enable_x64", True)
    rows, info = bench(args.batch, args.steps, args.dtype)
    text = table(rows, info)
    print(text)
    if args.out:
        write_atomic(args.out, text)
        print(f"written to {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
