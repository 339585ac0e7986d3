"""The profile of ``benchmarks/fit.py --profile STAGE``: cProfile's tables of the stage, the
cost of one evaluation of the stage's loss split by pieces, and torch.profiler's table of its
tensor ops (module docstring of ``benchmarks/fit.py``); and the markdown tables both print.
"""

from __future__ import annotations

import cProfile
import io
import math
import pstats
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

Row = tuple[str, float, float | None, float, float | None]
"""A breakdown row: piece, forward ms, its marginal ms, forward + backward ms, its marginal."""


def fmt(x: float | None, spec: str) -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, spec)


def markdown_table(header: list[str], rows: list[list[str]]) -> str:
    """A markdown table, the first column left-aligned, the others right-aligned."""
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]

    def line(cells: list[str]) -> str:
        pairs = enumerate(zip(cells, widths, strict=True))
        out = [c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in pairs]
        return "| " + " | ".join(out) + " |"

    rule = "|" + "|".join("-" * (w + 2) for w in widths) + "|"
    return "\n".join([line(header), rule, *(line(r) for r in rows)])


def _short(key: tuple[str, int, str]) -> str:
    file, line, name = key
    if file == "~":
        return name  # a builtin or C function
    p = Path(file)
    parts = p.parts
    if "physmotion" in parts:
        rel = "/".join(parts[parts.index("physmotion") :])
    elif "torch" in parts:
        rel = "/".join(parts[len(parts) - 1 - parts[::-1].index("torch") :])
    else:
        rel = p.name
    return f"{rel}:{line}({name})"


def profile_tables(profiler: cProfile.Profile, top: int) -> str:
    stats = pstats.Stats(profiler, stream=io.StringIO())
    total = max(stats.total_tt, 1e-12)  # type: ignore[attr-defined]
    rows = [
        (key, nc, tt, ct)
        for key, (_cc, nc, tt, ct, _callers) in stats.stats.items()  # type: ignore[attr-defined]
    ]
    buf = io.StringIO()
    buf.write(f"cProfile: {total:.1f} s profiled in all\n\n")
    buf.write("top functions by own time (tottime):\n\n")
    buf.write(f"| {'function':<72} | {'calls':>8} | {'own s':>7} | {'own %':>5} | {'cum s':>7} |\n")
    buf.write(f"|{'-' * 74}|{'-' * 10}|{'-' * 9}|{'-' * 7}|{'-' * 9}|\n")
    for key, nc, tt, ct in sorted(rows, key=lambda r: -r[2])[:top]:
        buf.write(
            f"| {_short(key)[:72]:<72} | {nc:8d} | {tt:7.2f} | {100 * tt / total:5.1f} | "
            f"{ct:7.2f} |\n"
        )
    buf.write("\nphysmotion functions by cumulative time (cumtime, includes what they call):\n\n")
    buf.write(f"| {'function':<72} | {'calls':>8} | {'cum s':>7} | {'cum %':>5} |\n")
    buf.write(f"|{'-' * 74}|{'-' * 10}|{'-' * 9}|{'-' * 7}|\n")
    ours = [r for r in rows if "physmotion" in Path(r[0][0]).parts]
    for key, nc, _tt, ct in sorted(ours, key=lambda r: -r[3])[:top]:
        buf.write(f"| {_short(key)[:72]:<72} | {nc:8d} | {ct:7.2f} | {100 * ct / total:5.1f} |\n")
    return buf.getvalue()


def op_table(fn, params, top: int, calls: int = 2) -> str:
    """torch.profiler's ops by own (self) CPU time over ``calls`` forward + backward calls
    of ``fn`` (a markdown table): which tensor ops the evaluation's time goes to, backward
    ops included (their names end in ``Backward0``)."""
    from torch.profiler import ProfilerActivity, profile

    def once() -> None:
        for p in params:
            p.grad = None
        fn().backward()

    once()  # warm-up
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(calls):
            once()
    events = [e for e in prof.key_averages() if e.key != "ProfilerStep*"]
    total = sum(e.self_cpu_time_total for e in events) or 1.0
    rows = [
        [
            e.key[:48],
            str(e.count // calls),
            f"{e.self_cpu_time_total / 1e3 / calls:.1f}",
            f"{100 * e.self_cpu_time_total / total:.1f}",
        ]
        for e in sorted(events, key=lambda e: -e.self_cpu_time_total)[:top]
    ]
    head = (
        f"torch ops of one evaluation (forward + backward), {total / 1e3 / calls:.0f} ms of own "
        f"op time per evaluation (profiler overhead included), {len(events)} distinct ops, "
        f"{sum(e.count for e in events) // calls} op calls:\n\n"
    )
    return head + markdown_table(["op", "calls", "own ms", "own %"], rows)


def min_ms(fn, repeats: int) -> float:
    """The fastest of ``repeats`` timed calls of ``fn`` after one warm-up call (ms): on a shared
    machine the minimum estimates the cost without contention, the median does not."""
    fn()
    return 1e3 * min(_seconds(fn) for _ in range(repeats))


def _seconds(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def _load_fit_inputs(kw: dict[str, Any]):
    """The stage's inputs, read as make_kinfit_artifact / make_physfit_artifact read them."""
    from physmotion.fitting.inputs import read_fit_inputs
    from physmotion.fitting.starting_point import KinfitChoices

    src_path = kw["smooth_path"] if "smooth_path" in kw else kw["start_path"]
    inp = read_fit_inputs(
        src_path, kw["keypoints_path"], kw["shape_space_path"], kw["pose_prior_path"], "fit"
    )
    extra = {}
    if "start_path" in kw:  # physfit init: kinfit, with what the kinematic fit chose
        extra = {"kinfit": KinfitChoices.read(inp.source)}
    return inp.motion, inp.det, inp.shape_space, inp.pose_prior, inp.fps, extra


def _motion_scalar(m) -> Any:
    """A scalar through every output of the motion model (so backward reaches every input)."""
    return m.joints.sum() + m.local_quat.sum() + m.root_quat.sum() + m.bone_lengths.sum()


class _Meter:
    """Times pieces of a loss evaluation into breakdown rows (:func:`breakdown`)."""

    def __init__(self, repeats: int):
        self.repeats = repeats
        self.rows: list[Row] = []

    def __call__(
        self, name: str, fn: Callable[[], Any], params, base: tuple[float, float] | None = None
    ) -> tuple[float, float]:
        """Forward and forward + backward ms of ``fn`` (a scalar), as a row; with ``base``
        (the motion model alone) also their marginals."""
        import torch

        def forward() -> None:
            with torch.no_grad():
                fn()

        def forward_backward() -> None:
            for p in params:
                p.grad = None
            fn().backward()

        f, b = min_ms(forward, self.repeats), min_ms(forward_backward, self.repeats)
        if base is None:
            self.rows.append((name, f, None, b, None))
        else:
            self.rows.append((name, f, f - base[0], b, b - base[1]))
        return f, b


def _one_thread(fn: Callable[[], Any]) -> Callable[[], Any]:
    """``fn`` run on 1 torch thread (the others restored after)."""
    import torch

    threads = torch.get_num_threads()

    def run():
        torch.set_num_threads(1)
        try:
            return fn()
        finally:
            torch.set_num_threads(threads)

    return run


def _kinematic_pieces(
    meter: _Meter, kin_model, kin_loss, fps: float, params
) -> tuple[float, float]:
    """The motion model alone, then each kinematic term's marginal over it."""
    from physmotion.fitting.losses import smoothness_terms

    def motion_only():
        return _motion_scalar(kin_model())

    def kin_term(name: str):
        def fn():
            m = kin_model()
            return _motion_scalar(m) + kin_loss.terms(m, kin_model.scale, kin_model.beta)[name]

        return fn

    def smoothness():
        m = kin_model()
        s = smoothness_terms(m.local_quat, m.joints, fps)
        return _motion_scalar(m) + s["thetaacc"] + s["pacc"]

    base = meter("motion model: splines + forward kinematics", motion_only, params)
    for name in ("2d", "3d", "gmm"):
        meter(f"  + term {name}", kin_term(name), params, base)
    meter("  + terms thetaacc + pacc", smoothness, params, base)
    return base


def _physics_pieces(meter: _Meter, model, fps: float, base: tuple[float, float]) -> None:
    """Each physics piece's marginal over the motion model, and the forces' terms alone."""
    from physmotion.body.contacts import contact_points_world
    from physmotion.body.mass import body_params
    from physmotion.dynamics.finite_differences import finite_differences
    from physmotion.dynamics.rnea import root_residual
    from physmotion.fitting import physics_losses as pl

    kin_model, forces = model.kin, model.forces
    all_params, force_params = list(model.parameters()), list(forces.parameters())

    def body_points():
        m = kin_model()
        body = body_params(m.bone_lengths)
        return _motion_scalar(m) + contact_points_world(m.joints, m.global_quat, body).sum()

    def fd_only():
        m = kin_model()
        d = finite_differences(m.root_pos, m.root_quat, m.local_quat, fps)
        return _motion_scalar(m) + d.v.sum() + d.a.sum()

    def dynamics():
        m = kin_model()
        body = body_params(m.bone_lengths)
        d = finite_differences(m.root_pos, m.root_quat, m.local_quat, fps)
        f = forces() * pl.force_unit(body.mass.sum())
        r = root_residual(
            d.root_pos, d.root_quat, d.local_quat, d.v, d.a, f[1:-1], body, validate=False
        ).per_kg
        return _motion_scalar(m) + pl.dynamics_loss(r)

    def contacts_pen():
        m = kin_model()
        body = body_params(m.bone_lengths)
        pts = contact_points_world(m.joints, m.global_quat, body)
        ct = pl.contact_terms(pts, pl.contact_variable(forces()), fps)
        return _motion_scalar(m) + ct["e"] + ct["edot"] + pl.penetration_loss(pts)

    def force_terms():
        scaled = forces()
        return pl.friction_loss(scaled) + pl.force_cap_loss(scaled)

    meter("  + body model + contact points", body_points, all_params, base)
    meter("  + finite differences (v, a)", fd_only, all_params, base)
    meter("  + dynamics: body, FD, forces, root residual", dynamics, all_params, base)
    meter("  + contact terms e, edot, pen (+ forces)", contacts_pen, all_params, base)
    meter("forces spline + friction + cap alone", force_terms, force_params)


def _warmup_rows(meter: _Meter, model, loss) -> None:
    """The force warm-up's evaluation, uncached and as run: the motion's parameters held
    (requires_grad False), as fit_physics does; "cached" computes everything that depends on
    the motion alone once."""
    kin_params, force_params = list(model.kin.parameters()), list(model.forces.parameters())
    for p in kin_params:
        p.requires_grad_(False)
    meter("evaluation, force warm-up, uncached", lambda: loss(model)[0], force_params)
    warmup_cached = loss.held_motion(model)
    meter(
        "evaluation, force warm-up, motion cached (as run)",
        lambda: warmup_cached()[0],
        force_params,
    )
    for p in kin_params:
        p.requires_grad_(True)


def breakdown(stage: str, kw: dict[str, Any], repeats: int, top: int) -> tuple[list[Row], str]:
    """One evaluation of the stage's loss on this chunk, split by pieces: rows (piece,
    forward ms, its marginal ms, forward + backward ms, its marginal ms), each the fastest of
    ``repeats`` calls (:func:`min_ms`); and the torch ops of one evaluation
    (:func:`op_table`).

    The models are built from the stage's inputs with the library's own functions, as
    ``fit_kinematics`` / ``fit_physics`` build them (physfit: ``init: kinfit``, the contact
    forces at their initial values). A marginal is (the motion model + the piece) minus the
    motion model alone.
    """
    import logging

    import torch

    from physmotion.fitting.kinematic_settings import resolve_config as kin_resolve
    from physmotion.fitting.physfit import prepare_physics
    from physmotion.fitting.starting_point import prepare_fit

    init, det, space, prior, fps, extra = _load_fit_inputs(kw)
    log = logging.getLogger("physmotion.benchmark")
    meter = _Meter(repeats)
    several = torch.get_num_threads() > 1
    if stage == "kinfit":
        kin_cfg = kin_resolve(kw.get("kinfit_config"))
        setup = prepare_fit(init, det, space, prior, fps, kin_cfg, log, "breakdown")
        model, loss = setup.model, setup.loss
        params = list(model.parameters())
        meter("evaluation (as the fit runs it)", lambda: loss(model)[0], params)
        if several:
            meter("evaluation, 1 torch thread", _one_thread(lambda: loss(model)[0]), params)
        _kinematic_pieces(meter, model, loss, fps, params)
        return meter.rows, op_table(lambda: loss(model)[0], params, top)
    prob = prepare_physics(
        init,
        det,
        space,
        prior,
        fps,
        kw.get("physfit_config"),
        None if extra else kw.get("kinfit_config"),
        **extra,
        log=log,
        desc="breakdown",
    )
    model, loss = prob.model, prob.loss
    params = list(model.parameters())
    meter("evaluation, joint fit (as run)", lambda: loss(model)[0], params)
    if several:
        meter("evaluation, joint fit, 1 torch thread", _one_thread(lambda: loss(model)[0]), params)
    _warmup_rows(meter, model, loss)
    base = _kinematic_pieces(meter, model.kin, loss.kin_loss, fps, params)
    _physics_pieces(meter, model, fps, base)
    return meter.rows, op_table(lambda: loss(model)[0], params, top)


def print_profile(stage: str, r: dict[str, Any], repeats: int, threads: str) -> None:
    """The profile's part of the report: cProfile's tables, the breakdown, the ops."""
    print()
    print(f"## {stage} under cProfile (the iterations of the table above)")
    print()
    print(r["profile"])
    print(
        f"## one {stage} loss evaluation on this chunk by pieces (ms, fastest of "
        f"{repeats}, {threads} unless said)"
    )
    print()
    header = ["piece", "fwd", "fwd marginal", "fwd+bwd", "fwd+bwd marginal"]
    rows = [
        [n, fmt(f, ".1f"), fmt(fm, ".1f"), fmt(b, ".1f"), fmt(bm, ".1f")]
        for n, f, fm, b, bm in r["breakdown"]
    ]
    print(markdown_table(header, rows))
    print()
    print("'+' rows: marginal = (motion model + the piece) - (motion model alone); fwd: no")
    print("autograd; fwd+bwd: forward and backward through a scalar of the piece's outputs.")
    print()
    print(f"## {stage}: {r['ops']}")
