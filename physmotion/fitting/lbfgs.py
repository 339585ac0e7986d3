"""The L-BFGS loop both fits run (SPEC "L-BFGS").

:func:`run_lbfgs`: ``torch.optim.LBFGS`` with history 100, ``lr = 1``, strong-Wolfe line
search, stepped one iteration at a time so that each iteration's loss terms are recorded (the
closure caches recent evaluations, so the re-evaluation at the start of each step costs
nothing). It stops after ``iterations`` iterations, or early on torch's own tolerances
(``tolerance_grad`` on the gradient's max-norm, ``tolerance_change`` on the loss change and on
the step), and keeps the best iterate: a non-finite loss or a loss increase ends the run and
restores it. The iterations and function evaluations actually run are returned
(:class:`OptimResult`), and :func:`loss_datasets` turns its per-iteration history into an
artifact's ``loss/*``.
"""

from __future__ import annotations

import logging
import math
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from physmotion.body.rotations import Tensor
from physmotion.errors import InputError

_LOG = logging.getLogger(__name__)

_MAX_LS = 25
"""Most loss evaluations one strong-Wolfe line search may use (torch's ``max_ls``)."""

LossFn = Callable[[], tuple[Tensor, dict[str, Tensor]]]
"""A loss of the current parameters: the total and the weighted terms by name."""


@dataclass
class OptimResult:
    """What :func:`run_lbfgs` did.

    Attributes:
        iterations: L-BFGS iterations run (each accepted line-search step counts once).
        evaluations: loss-and-gradient evaluations (closure calls that computed).
        history: ``{"total": [...], term: [...]}`` weighted values at the start (entry 0) and
            after each iteration (float lists of length ``iterations + 1``; a term absent
            from the loss is 0).
        best_iteration: the iteration whose parameters were kept.
        stop_reason: ``iterations``, ``tolerance_grad``, ``tolerance_change``, ``diverged``.
        seconds: wall time of the loop.
    """

    iterations: int
    evaluations: int
    history: dict[str, list[float]]
    best_iteration: int
    stop_reason: str
    seconds: float
    messages: list[str] = field(default_factory=list)

    def attrs(self) -> dict[str, Any]:
        """The artifact's root attributes of the run (``iterations`` ... ``fit_seconds``)."""
        return {
            "iterations": self.iterations,
            "evaluations": self.evaluations,
            "best_iteration": self.best_iteration,
            "stop_reason": self.stop_reason,
            "fit_seconds": self.seconds,
        }

    def summary(self) -> str:
        """One line for the log: iterations, evaluations, time, stop reason, loss start -> kept."""
        h = self.history["total"]
        return (
            f"{self.iterations} iterations, {self.evaluations} evaluations, {self.seconds:.1f} s "
            f"({self.stop_reason}); loss {h[0]:.6g} -> {h[self.best_iteration]:.6g} "
            f"(best iteration {self.best_iteration})"
        )


class _CachedClosure:
    """An L-BFGS closure that caches its last few evaluations by parameter values.

    ``torch.optim.LBFGS.step`` starts by evaluating the loss at the current parameters,
    which, when stepping one iteration at a time, is the point the previous line search
    accepted: usually already evaluated. A cache hit restores the gradient and returns the
    stored loss without recomputing.
    """

    def __init__(
        self,
        params: list[torch.nn.Parameter],
        loss_fn: LossFn,
        size: int = 32,
    ):
        self.params = params
        self.loss_fn = loss_fn
        self.size = size
        self.cache: list[tuple[Tensor, Tensor, float, dict[str, float]]] = []
        self.evaluations = 0
        self.last: tuple[float, dict[str, float]] = (math.nan, {})
        # the dtype of the loss handed to torch (it reads it back as a Python float)
        self.dtype = params[0].dtype if params else torch.float64

    def _flat(self) -> Tensor:
        return torch.cat([p.detach().reshape(-1) for p in self.params])

    def lookup(self, x: Tensor) -> tuple[Tensor, float, dict[str, float]] | None:
        for cx, grad, loss, terms in reversed(self.cache):
            if torch.equal(cx, x):
                return grad, loss, terms
        return None

    def __call__(self) -> Tensor:
        x = self._flat()
        hit = self.lookup(x)
        if hit is not None:
            grad, loss, terms = hit
            offset = 0
            for p in self.params:
                n = p.numel()
                p.grad = grad[offset : offset + n].view_as(p).clone()
                offset += n
            self.last = (loss, terms)
            return torch.tensor(loss, dtype=self.dtype)
        for p in self.params:
            p.grad = None
        total, weighted = self.loss_fn()
        if total.requires_grad:
            total.backward()
        grads = []
        for p in self.params:
            g = p.grad if p.grad is not None else torch.zeros_like(p)
            p.grad = g
            grads.append(g.reshape(-1))
        loss = float(total.detach())
        terms = {k: float(v.detach()) for k, v in weighted.items()}
        grad = torch.cat(grads).detach().clone()
        if not math.isfinite(loss) or not bool(torch.isfinite(grad).all()):
            # A non-finite value must not poison the L-BFGS history: report +inf, zero grad.
            for p in self.params:
                p.grad = torch.zeros_like(p)
            loss = math.inf
        self.evaluations += 1
        self.cache.append((x, grad, loss, terms))
        if len(self.cache) > self.size:
            self.cache.pop(0)
        self.last = (loss, terms)
        return torch.tensor(loss, dtype=self.dtype)


class _Record:
    """The per-iteration history and the best iterate of one :func:`run_lbfgs`."""

    def __init__(
        self, params: list[torch.nn.Parameter], term_names: Sequence[str], loss0: float, terms0
    ):
        self.params = params
        self.term_names = tuple(term_names)
        self.history: dict[str, list[float]] = {"total": [loss0]}
        for name in self.term_names:
            self.history[name] = [terms0.get(name, 0.0)]
        self.best_loss, self.best_iteration = loss0, 0
        self.best_params = [p.detach().clone() for p in params]
        self.done = 0

    def add(self, it: int, loss: float, terms: Mapping[str, float]) -> None:
        self.done = it
        self.history["total"].append(loss)
        for name in self.term_names:
            self.history[name].append(terms.get(name, 0.0) if math.isfinite(loss) else math.nan)

    def keep_if_best(self, it: int, loss: float) -> None:
        if loss < self.best_loss:
            self.best_loss, self.best_iteration = loss, it
            self.best_params = [p.detach().clone() for p in self.params]

    def restore_best(self) -> None:
        with torch.no_grad():
            for p, b in zip(self.params, self.best_params, strict=True):
                p.copy_(b)


def _step_below_tolerance(opt: torch.optim.LBFGS, param: Tensor, tolerance: float) -> bool:
    """Whether the last L-BFGS step (direction ``d`` times length ``t``) moved no parameter by
    more than ``tolerance`` (torch's own test on the step)."""
    state = opt.state[param]
    step, t = state.get("d"), state.get("t")
    return step is not None and t is not None and float(step.abs().max()) * t <= tolerance


def _iterate(
    opt: torch.optim.LBFGS,
    closure: _CachedClosure,
    record: _Record,
    iterations: int,
    tolerance_grad: float,
    tolerance_change: float,
    bar: tqdm,
    log: logging.Logger,
    desc: str,
    log_every: int,
) -> str:
    """Step ``opt`` up to ``iterations`` times into ``record``; the stop reason."""
    params = record.params
    prev_loss = record.history["total"][0]
    for it in range(1, iterations + 1):
        grad = torch.cat([p.grad.reshape(-1) for p in params])
        if float(grad.abs().max()) <= tolerance_grad:
            return "tolerance_grad"
        opt.step(closure)
        # The point the line search accepted (evaluated during the search: a cache hit).
        closure()
        loss, terms = closure.last
        record.add(it, loss, terms)
        bar.update(1)
        bar.set_postfix(loss=f"{loss:.6g}", refresh=False)
        if log_every and it % log_every == 0:
            log.info("%s: iteration %d, loss %.6g", desc, it, loss)
        if not math.isfinite(loss) or loss > prev_loss:
            log.warning(
                "%s: iteration %d: loss %.6g after %.6g (%s); keeping iteration %d",
                desc,
                it,
                loss,
                prev_loss,
                "not finite" if not math.isfinite(loss) else "increase",
                record.best_iteration,
            )
            return "diverged"
        record.keep_if_best(it, loss)
        if abs(prev_loss - loss) < tolerance_change or _step_below_tolerance(
            opt, params[0], tolerance_change
        ):
            return "tolerance_change"
        prev_loss = loss
    return "iterations"


def run_lbfgs(
    model: torch.nn.Module,
    loss_fn: LossFn,
    iterations: int,
    *,
    term_names: Sequence[str],
    history_size: int = 100,
    lr: float = 1.0,
    tolerance_grad: float = 1e-7,
    tolerance_change: float = 1e-9,
    progress: bool = False,
    desc: str = "fit",
    log: logging.Logger | None = None,
    log_every: int = 50,
) -> OptimResult:
    """Minimise ``loss_fn()`` over ``model``'s parameters that require a gradient with L-BFGS
    (strong Wolfe), keeping the best iterate (module docstring); ``term_names``: the weighted
    terms recorded per iteration (a term absent from the loss is 0). ``model`` ends at the
    kept parameters.

    Raises:
        InputError: if the loss at the start is not finite.
    """
    log = log or _LOG
    params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.LBFGS(
        params,
        lr=lr,
        max_iter=1,
        # One iteration per step; the line search may use up to _MAX_LS evaluations (torch's
        # default max_ls; with max_eval left at None it would be max_iter * 5 // 4 = 1).
        max_eval=1 + _MAX_LS,
        tolerance_grad=tolerance_grad,
        tolerance_change=tolerance_change,
        history_size=history_size,
        line_search_fn="strong_wolfe",
    )
    closure = _CachedClosure(params, loss_fn)
    start = time.perf_counter()
    closure()
    loss0, terms0 = closure.last
    if not math.isfinite(loss0):
        raise InputError(f"{desc}: the loss at the initial motion is not finite ({loss0})")
    record = _Record(params, term_names, loss0, terms0)
    bar = tqdm(
        total=iterations,
        desc=desc,
        file=sys.stderr,
        disable=not progress,
        mininterval=1.0,
        dynamic_ncols=True,
    )
    try:
        stop = _iterate(
            opt, closure, record, iterations, tolerance_grad, tolerance_change, bar, log, desc,
            log_every,
        )  # fmt: skip
    finally:
        bar.close()
    record.restore_best()
    return OptimResult(
        iterations=record.done,
        evaluations=closure.evaluations,
        history=record.history,
        best_iteration=record.best_iteration,
        stop_reason=stop,
        seconds=time.perf_counter() - start,
    )


def loss_datasets(
    history: Mapping[str, Sequence[float]], term_units: Mapping[str, str]
) -> dict[str, tuple[np.ndarray, str]]:
    """``loss/<term>`` and ``loss/total`` (float64) from an :class:`OptimResult` history,
    each with its unit: ``w_<term> x (<the unweighted term's unit>)``."""
    out = {}
    for name, values in history.items():
        if name == "total":
            unit = "weighted loss"
        elif name == "gmm":
            unit = "w_gmm x (nats: -log p_GMM, mean over frames)"
        else:
            unit = f"w_{name} x ({term_units.get(name, '')})"
        out[f"loss/{name}"] = (np.asarray(values, dtype=np.float64), unit)
    return out
