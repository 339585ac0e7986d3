"""Throughput of the batched inverse dynamics beside pinocchio, on this CPU.

    python benchmarks/rnea.py [--frames 2000] [--threads 2] [--repeats 15] [--no-tune-malloc]

Times, at T frames (default 2000, one chunk) with torch on N threads (default 2):

* ``rnea``: physmotion.dynamics.rnea.rnea, all 75 generalised forces (Featherstone's RNEA);
* ``root_residual``: physmotion.dynamics.rnea.root_residual with its default method (what the
  physics fit evaluates: eq. 3's root residual with 8 contact forces): the fused C kernel
  when it is available (``kernel`` in the row name), else torch;
* ``root_residual composite``: the same in torch (``method="composite"``), the baseline;

each forward only (no autograd) and forward + backward (autograd through a scalar loss to
every input that the fit optimises: configuration, velocities, accelerations, contact forces
and the body's mass model as a differentiable function of the bone lengths,
physmotion.body.mass.body_params, built inside the timed call), in float64 and float32; and
beside them pinocchio's
``rnea`` and ``computeRNEADerivatives`` on the same model, looped over the frames in Python
(time per frame -> frames/s). Each figure is the median of ``repeats`` timed runs after
warm-up. The target line checks root_residual forward + backward, float64, at T = 2000
against 20 ms.

The load average is printed because the machine may be shared: timings of a loaded machine
are not comparable (torch's threads wait for each other when a core is busy).
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from collections.abc import Callable

import numpy as np
import torch

from physmotion.body import kinematics, skeleton
from physmotion.body import mass as body_module
from physmotion.body.contacts import contact_offsets
from physmotion.body.mass import BodyParams
from physmotion.dynamics import rnea as dynamics

TARGET_MS = 20.0


def make_body() -> tuple[BodyParams, str]:
    """The real mass model on the template skeleton when it exists, else a plausible stand-in."""
    bl = torch.as_tensor(skeleton.TEMPLATE_BONE_LENGTHS, dtype=torch.float64)
    body_params = getattr(body_module, "body_params", None)
    if body_params is not None:
        return body_params(bl), "physmotion.body.mass.body_params(template bone lengths)"
    rng = np.random.default_rng(0)
    n = skeleton.NUM_JOINTS
    mass = torch.full((n,), 70.0 / n, dtype=torch.float64)
    inertia = torch.as_tensor(np.stack([np.diag(rng.uniform(0.01, 0.1, 3))] * n))
    stand_in = BodyParams(
        offsets=kinematics.rest_offsets(bl),
        bone_lengths=bl,
        mass=mass,
        com=torch.as_tensor(rng.normal(size=(n, 3)) * 0.05),
        inertia=inertia,
        contact_offsets=contact_offsets(bl),
    )
    return stand_in, "stand-in body (physmotion.body.mass.body_params missing)"


def random_inputs(t: int, dtype: torch.dtype, seed: int = 0) -> dict[str, torch.Tensor]:
    rng = np.random.default_rng(seed)

    def quats(*shape: int) -> torch.Tensor:
        q = rng.normal(size=(*shape, 4))
        return torch.as_tensor(q / np.linalg.norm(q, axis=-1, keepdims=True), dtype=dtype)

    return {
        "root_pos": torch.as_tensor(rng.normal(size=(t, 3)), dtype=dtype),
        "root_quat": quats(t),
        "local_quat": quats(t, skeleton.NUM_JOINTS - 1),
        "v": torch.as_tensor(rng.normal(size=(t, dynamics.NV)), dtype=dtype),
        "a": torch.as_tensor(rng.normal(size=(t, dynamics.NV)) * 10, dtype=dtype),
        "forces": torch.as_tensor(rng.normal(size=(t, 8, 3)) * 100, dtype=dtype),
    }


def median_ms(fn: Callable[[], object], repeats: int, warmup: int = 3) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


METHODS = ("rnea", "root_residual", "root_residual composite")


def time_ours(body: BodyParams, t: int, dtype: torch.dtype, repeats: int) -> dict[str, float]:
    x = random_inputs(t, dtype)
    leaves = {k: v.clone().requires_grad_() for k, v in x.items() if k != "root_pos"}
    body_params = getattr(body_module, "body_params", None)
    bone_lengths = body.bone_lengths.to(dtype).clone().requires_grad_()
    b_leaves = {
        k: getattr(body, k).to(dtype).clone().requires_grad_()
        for k in ("offsets", "mass", "com", "inertia", "contact_offsets")
    }

    def grad_body() -> BodyParams:
        if body_params is not None:  # the mass model as a function of the bone lengths
            return body_params(bone_lengths)
        return BodyParams(bone_lengths=body.bone_lengths.to(dtype), **b_leaves)

    plain_body = BodyParams(
        **{k: getattr(body, k).to(dtype).detach() for k in BodyParams.__dataclass_fields__}
    )

    def run(method: str, inputs: dict, b: BodyParams) -> torch.Tensor:
        if method == "rnea":
            return dynamics.rnea(
                x["root_pos"], inputs["root_quat"], inputs["local_quat"], inputs["v"],
                inputs["a"], b, validate=False,
            )  # fmt: skip
        return dynamics.root_residual(
            x["root_pos"], inputs["root_quat"], inputs["local_quat"], inputs["v"], inputs["a"],
            inputs["forces"], b, validate=False,
            method="composite" if method.endswith("composite") else "auto",
        ).wrench  # fmt: skip

    out = {}
    for method in METHODS:

        def forward(method: str = method) -> None:
            with torch.no_grad():
                run(method, x, plain_body)

        def forward_backward(method: str = method) -> None:
            for leaf in (*leaves.values(), bone_lengths, *b_leaves.values()):
                leaf.grad = None
            run(method, leaves, grad_body()).square().sum().backward()

        name = method
        if method == "root_residual":
            name += " (kernel)" if dynamics.kernel_available() else " (torch)"
        out[f"{name} fwd"] = median_ms(forward, repeats)
        out[f"{name} fwd+bwd"] = median_ms(forward_backward, repeats)
    return out


def time_pinocchio(body: BodyParams, t: int, repeats: int) -> dict[str, float] | None:
    try:
        import pinocchio as pin
    except ImportError:
        return None
    model = pin.Model()
    ids: dict[int, int] = {}

    def visit(j: int) -> None:  # depth-first, as pinocchio's crba and derivatives require
        if j == 0:
            ids[j] = model.addJoint(0, pin.JointModelFreeFlyer(), pin.SE3.Identity(), "root")
        else:
            place = pin.SE3(np.eye(3), body.offsets[j].detach().numpy().astype(float))
            parent = ids[skeleton.PARENTS[j]]
            ids[j] = model.addJoint(parent, pin.JointModelSpherical(), place, f"j{j}")
        inertia = pin.Inertia(
            float(body.mass[j]),
            body.com[j].detach().numpy().astype(float),
            body.inertia[j].detach().numpy().astype(float),
        )
        model.appendBodyToJoint(ids[j], inertia, pin.SE3.Identity())
        for c in skeleton.children(j):
            visit(c)

    visit(0)
    data = model.createData()
    n = min(t, 500)  # per-frame cost is constant; time a slice of the frames
    x = random_inputs(n, torch.float64)
    qs = [pin.randomConfiguration(model, -np.ones(model.nq), np.ones(model.nq)) for _ in range(n)]
    for q, rp in zip(qs, x["root_pos"].numpy(), strict=True):
        q[:3] = rp
    vs = [v for v in np.random.default_rng(1).normal(size=(n, model.nv))]
    as_ = [a for a in np.random.default_rng(2).normal(size=(n, model.nv))]

    def loop(fn: Callable) -> Callable[[], None]:
        def run() -> None:
            for q, v, a in zip(qs, vs, as_, strict=True):
                fn(model, data, q, v, a)

        return run

    scale = t / n
    return {
        "pinocchio rnea": scale * median_ms(loop(pin.rnea), repeats),
        "pinocchio computeRNEADerivatives": scale
        * median_ms(loop(pin.computeRNEADerivatives), repeats),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=2000)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--no-tune-malloc", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    tuned = False if args.no_tune_malloc else dynamics.tune_malloc()
    kernel = dynamics.kernel_available()  # compiles it on first use, outside the timings
    body, body_name = make_body()
    t = args.frames
    load0 = os.getloadavg()

    rows: list[tuple[str, str, float]] = []
    pin_times = time_pinocchio(body, t, args.repeats)
    for dtype in (torch.float64, torch.float32):
        for name, ms in time_ours(body, t, dtype, args.repeats).items():
            rows.append((name, str(dtype).removeprefix("torch."), ms))
    load1 = os.getloadavg()

    print(f"# inverse dynamics benchmark, T = {t} frames, {args.threads} torch threads")
    print(f"# torch {torch.__version__}, {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} CPUs, malloc tuned: {tuned}, kernel: {kernel}")  # fmt: skip
    print(f"# body: {body_name}; load average before/after: {load0[0]:.2f} / {load1[0]:.2f}")
    print()
    cols = (f"{'method':<40}", f"{'dtype':<7}", f"{'ms / call':>9}", f"{'frames/s':>10}")
    cols += (f"{'ours / pinocchio':>16}",)
    print("| " + " | ".join(cols) + " |")
    print("|" + "|".join("-" * (len(c) + 2) for c in cols) + "|")
    if pin_times is not None:
        for name, ms in pin_times.items():
            print(
                f"| {name:<40} | {'float64':<7} | {ms:9.2f} | {1e3 * t / ms:10.0f} | {'1.00':>16} |"
            )
    for name, dtype, ms in rows:
        ratio = "n/a"
        if pin_times is not None:
            ref = pin_times[
                "pinocchio rnea" if name.endswith("fwd") else "pinocchio computeRNEADerivatives"
            ]
            ratio = f"{ref / ms:.2f}"
        print(f"| {name:<40} | {dtype:<7} | {ms:9.2f} | {1e3 * t / ms:10.0f} | {ratio:>16} |")
    print()
    print("ours / pinocchio: frames/s ratio; forward vs pinocchio rnea, forward+backward vs")
    print("computeRNEADerivatives (pinocchio: one frame at a time, looped in Python).")
    target = next(
        ms
        for n, d, ms in rows
        if n.startswith("root_residual (") and n.endswith("fwd+bwd") and d == "float64"
    )
    baseline = next(
        ms for n, d, ms in rows if n == "root_residual composite fwd+bwd" and d == "float64"
    )
    verdict = "PASS" if target <= TARGET_MS else "FAIL"
    print(
        f"target: root_residual forward+backward, float64, T = {t}: {target:.2f} ms "
        f"<= {TARGET_MS:.0f} ms: {verdict} (torch composite in the same run: {baseline:.2f} ms)"
    )


if __name__ == "__main__":
    main()
