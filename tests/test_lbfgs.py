"""The fits' L-BFGS loop (physmotion.fitting.lbfgs) on a quadratic with a known minimum."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from physmotion.errors import InputError
from physmotion.fitting import lbfgs

F64 = torch.float64
TERMS = ("2d", "3d")  # the quadratic reports "2d"; "3d" is absent from its loss


class _Quadratic(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.x = torch.nn.Parameter(torch.tensor([3.0, -2.0, 1.0], dtype=F64))

    def loss(self):
        a = torch.tensor([1.0, 10.0, 100.0], dtype=F64)
        value = (a * (self.x - 1.0) ** 2).sum()
        return value, {"2d": value}


def test_lbfgs_records_iterations_and_evaluations_and_stops_on_tolerance():
    m = _Quadratic()
    res = lbfgs.run_lbfgs(
        m, m.loss, 250, term_names=TERMS, tolerance_grad=1e-10, tolerance_change=1e-14
    )
    assert res.stop_reason in ("tolerance_grad", "tolerance_change")
    assert 0 < res.iterations < 50
    assert res.evaluations >= res.iterations
    np.testing.assert_allclose(m.x.detach().numpy(), 1.0, atol=1e-6)
    assert len(res.history["total"]) == res.iterations + 1
    assert res.history["2d"] == res.history["total"]
    assert res.history["3d"] == [0.0] * (res.iterations + 1)


def test_lbfgs_counts_each_evaluation_once():
    """Stepping one iteration at a time re-enters torch's step at the accepted point; the
    cache answers that call, so evaluations equal the loss computations actually done."""
    m = _Quadratic()
    calls = []

    def loss():
        calls.append(1)
        return m.loss()

    res = lbfgs.run_lbfgs(m, loss, 5, term_names=TERMS, tolerance_grad=0.0, tolerance_change=0.0)
    assert res.evaluations == len(calls)
    assert res.iterations == 5


def test_lbfgs_keeps_the_best_iterate_when_the_loss_turns_nan():
    m = _Quadratic()
    calls = []

    def loss():
        calls.append(1)
        value, terms = m.loss()
        if len(calls) > 4:
            value = value * float("nan")
        return value, terms

    res = lbfgs.run_lbfgs(m, loss, 50, term_names=TERMS, tolerance_grad=0.0, tolerance_change=0.0)
    # The line search rejects the NaN trial points (they count as +inf), cannot move, and the
    # loop stops; a NaN accepted point would stop it as "diverged". Either way the best
    # finite iterate is kept.
    assert res.stop_reason in ("diverged", "tolerance_change")
    assert res.iterations < 50
    assert torch.isfinite(m.x).all()
    kept = m.loss()[0].detach()
    finite = [v for v in res.history["total"] if math.isfinite(v)]
    assert float(kept) == pytest.approx(min(finite))
    assert float(kept) < res.history["total"][0]


def test_lbfgs_refuses_a_non_finite_start():
    m = _Quadratic()
    with pytest.raises(InputError, match="not finite"):
        lbfgs.run_lbfgs(m, lambda: (m.loss()[0] * float("inf"), {}), 5, term_names=TERMS)


def test_the_result_gives_the_artifact_attributes_and_a_log_line():
    m = _Quadratic()
    res = lbfgs.run_lbfgs(m, m.loss, 3, term_names=TERMS, tolerance_grad=0.0, tolerance_change=0.0)
    assert res.attrs() == {
        "iterations": 3,
        "evaluations": res.evaluations,
        "best_iteration": res.best_iteration,
        "stop_reason": "iterations",
        "fit_seconds": res.seconds,
    }
    assert res.summary().startswith(f"3 iterations, {res.evaluations} evaluations")
    datasets = lbfgs.loss_datasets(res.history, {"2d": "px^2"})
    assert datasets["loss/2d"][1] == "w_2d x (px^2)"
    np.testing.assert_array_equal(datasets["loss/total"][0], res.history["total"])
