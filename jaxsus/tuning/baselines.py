"""Derivative-free baselines for the VIC tuning: random search and CMA-ES.

Both minimise the same `Objective` over the same `VICSpace` as `tune`, on
roads drawn from the same training keys, and count their budget in the same
unit: controller road-seconds simulated for training (`road_s` in every
history row). They only simulate forward: one compiled batch evaluates a whole
population (candidates x roads, passive once).

- `random_search`: candidates uniform in the admissible box (the start
  included), all scored on one fixed training set so that scores are
  comparable; the incumbent is the best score so far. With the augmented
  Lagrangian (`Objective(constraints="lagrangian")`, the default) the best is
  chosen by the feasibility rule instead: a candidate that meets every
  constraint beats one that does not, feasible ones compare by their objective,
  infeasible ones by their total violation (a fixed set of candidates has no
  multipliers to update; this rule is the exact-constraint counterpart).
- `cma_es`: CMA-ES (the maintained `cma` package, an optional dependency:
  `pip install cma`, or `pip install -e ".[tune]"` in a checkout) on the
  unconstrained vector, a fresh road set per generation shared by its
  population (noisy, as the gradient's steps are); the incumbent is the
  distribution mean. The multipliers of the augmented Lagrangian are updated
  after each generation from its population's mean constraint values.
  Spaces of over `CMA_DIAGONAL_ABOVE` parameters (an MLP policy) use the
  diagonal (separable) CMA-ES: a full covariance of that size costs more
  than the simulations.
"""

from __future__ import annotations

import time

import jax.numpy as jnp
import numpy as np

from .._model import Model
from .._progress import Progress
from .._validate import JaxsusError
from .loss import CONSTRAINTS, Objective
from .optimise import (HeldOut, TuneResult, _check_counts, _scenarios, batched_terms,
                       check_time_budget, default_objective, finish, train_roads)
from .space import ModalSpace, SkyhookSpace, VICSpace, default_space

RANDOM_TAG = 2  # numpy stream of random search's candidates (training roads use fold_in tags)
NAN_LOSS = 1e3  # score of a candidate whose simulation diverged (CMA-ES needs a number)
CMA_DIAGONAL_ABOVE = 500  # parameters: beyond this CMA-ES adapts a diagonal covariance


def _setup(model, road, space, objective):
    scenarios = _scenarios(road, model)
    if space is None:
        space = default_space(model)
    return scenarios, space, default_objective(model) if objective is None else objective


def _rank_key(objective, terms):
    """Per candidate: the score random search minimises. The loss itself, or with the
    augmented Lagrangian the feasibility rule as one number: the objective when every
    constraint holds, else 1e6 plus the total violation."""
    loss = np.where(np.isfinite(terms["loss"]), np.asarray(terms["loss"]), np.inf)
    if getattr(objective, "constraints", "penalty") != "lagrangian":
        return loss
    viol = np.asarray(objective.violation(terms))
    key = np.where(viol > 0, 1e6 + viol, np.asarray(terms["objective"]))
    return np.where(np.isfinite(loss), key, np.inf)


def _roads(seed, k, scenarios, n_roads, n_steps, dt, delay=0):
    # the half car's front wheel runs `delay` samples ahead: n_steps periods need as many more
    return tuple(train_roads(seed, k, r, n_roads, n_steps + delay, dt, i)
                 for i, r in enumerate(scenarios))


class _Log:
    """History rows, held-out monitoring and the progress bar shared by both baselines."""

    def __init__(self, label, total, held, heldout_every, progress, time_budget=None):
        self.rows, self.held, self.every = [], held, heldout_every
        self.budget = time_budget
        self.bar = Progress(total, label, "evaluations", enabled=progress, every_s=5.0)
        self.t0, self.held_s = time.perf_counter(), 0.0

    def add(self, k, evals, road_s, u, terms, last) -> bool:
        """Log one round; True when the time budget is spent (the caller stops)."""
        row = {"step": k, "evaluations": evals, "road_s": road_s,
               "wall_s": time.perf_counter() - self.t0 - self.held_s, **terms}  # training only
        spent = self.budget is not None and row["wall_s"] >= self.budget
        last = last or spent
        note = f"incumbent loss {terms['loss']:.4f}"
        if self.held is not None and self.every and ((k + 1) % self.every == 0 or last):
            t = time.perf_counter()
            h = self.held(u)
            self.held_s += time.perf_counter() - t
            row.update({f"heldout_{n}": v for n, v in h.items()})
            note += f", held-out loss {h['loss']:.4f}"
        self.rows.append(row)
        self.bar.update(evals, note)
        return spent


def _terms_row(terms, i) -> dict:
    return {k: float(v[i]) for k, v in terms.items()}


def random_search(model: Model, road, *, space: VICSpace | None = None,
                  objective: Objective | None = None, n_roads: int = 64, n_steps: int = 10000,
                  evaluations: int = 1000, batch: int = 16, seed: int = 0,
                  heldout: tuple[int, int] | None = None, heldout_every: int = 0,
                  progress: bool = True, sigma: float = 0.5,
                  time_budget: float | None = None) -> TuneResult:
    """Random search in the admissible box of `space` (default: the full VIC space), or
    for a space without a box (a `Preview` law's `PreviewSpace`) normal steps of `sigma`
    (in the space's scaled units) around the start.

    `evaluations` candidates in rounds of `batch` (the first candidate is the start,
    `model.controller`), each scored on the same `n_roads` x `n_steps` training roads
    of `seed`; the incumbent is the best score (with the augmented Lagrangian: the
    feasibility rule of the module docstring). History: one row per round.
    `time_budget` (s of training wall time): stop after the first round past it.
    """
    from ..vehicles.convoy import refuse_convoy
    refuse_convoy(getattr(model, "vehicle", None), "random_search")
    scenarios, space, objective = _setup(model, road, space, objective)
    check_time_budget(time_budget)
    _check_counts(n_roads=(n_roads, 1), n_steps=(n_steps, 2), evaluations=(evaluations, 1),
                  batch=(batch, 1), heldout_every=(heldout_every, 0))
    dt = float(model.dt)
    f = batched_terms(space, objective, model)
    roads = _roads(seed, 0, scenarios, n_roads, n_steps, dt, model.vehicle.delay_steps)
    per_eval = len(scenarios) * n_roads * n_steps * dt
    held = (HeldOut(model, scenarios, space, objective, seed, *heldout)
            if heldout is not None else None)
    rng = np.random.default_rng([seed, RANDOM_TAG])
    boxed = isinstance(space, (VICSpace, ModalSpace, SkyhookSpace))  # a box to draw from; else
    # around the start
    u0 = np.asarray(space.from_controller(model.controller))
    if boxed:
        lo, hi = np.asarray(space.lo), np.asarray(space.hi)
    log = _Log("random search", evaluations, held, heldout_every, progress, time_budget)
    best_u, best, best_key = None, None, np.inf
    done, k = 0, 0
    try:
        while done < evaluations:
            m = min(batch, evaluations - done)
            if boxed:
                x = lo + (hi - lo) * rng.uniform(size=(m, space.size))
                U = np.stack([space.from_values(xi) for xi in x])
            else:  # unbounded gains: normal steps of `sigma` around the start
                U = u0 + sigma * rng.standard_normal((m, space.size))
            if done == 0:
                U[0] = u0
            terms = f(jnp.asarray(U), roads)
            key = _rank_key(objective, terms)
            i = int(np.argmin(key))
            if best is None or key[i] < best_key:
                best_u, best, best_key = U[i], _terms_row(terms, i), key[i]
            done += m
            if log.add(k, done, done * per_eval, best_u, best, done >= evaluations):
                break
            k += 1
    finally:
        log.bar.close()
    return finish(TuneResult(vic=space.to_controller(jnp.asarray(best_u), model.controller),
                             u=best_u, history=log.rows), held, objective)


def cma_es(model: Model, road, *, space: VICSpace | None = None,
           objective: Objective | None = None, n_roads: int = 64, n_steps: int = 10000,
           generations: int = 100, popsize: int | None = None, sigma0: float = 1.0,
           seed: int = 0, fixed_roads: bool = False, heldout: tuple[int, int] | None = None,
           heldout_every: int = 0, progress: bool = True,
           time_budget: float | None = None) -> TuneResult:
    """CMA-ES (package `cma`) on the unconstrained vector of `space`, from `model.controller`.

    `popsize` candidates per generation (default CMA-ES's 4 + 3 ln(size)), `sigma0` the
    initial step in the unconstrained coordinates (1 = one logit unit), each generation
    scored on the training roads of step k (or step 0 with `fixed_roads`), as `tune`
    draws them. The incumbent is the distribution mean. History: one row per generation
    (the mean's score is that generation's population mean's, not a new simulation).
    The augmented Lagrangian's multipliers are updated after each generation from the
    population's mean constraint values (`lambda_*` in the history: those it was scored
    with). Above `CMA_DIAGONAL_ABOVE` parameters the covariance is diagonal.
    `time_budget` (s of training wall time): stop after the first generation past it.
    """
    from ..vehicles.convoy import refuse_convoy
    refuse_convoy(getattr(model, "vehicle", None), "cma_es")
    try:
        import cma
    except ImportError:
        raise JaxsusError("CMA-ES needs the `cma` package: pip install cma (in a jaxsus "
                          "checkout: pip install -e '.[tune]')") from None
    scenarios, space, objective = _setup(model, road, space, objective)
    check_time_budget(time_budget)
    _check_counts(n_roads=(n_roads, 1), n_steps=(n_steps, 2), generations=(generations, 1),
                  heldout_every=(heldout_every, 0))
    if popsize is not None:
        _check_counts(popsize=(popsize, 2))
    if not (np.isfinite(sigma0) and sigma0 > 0):
        raise JaxsusError(f"sigma0 must be > 0, got {sigma0}")
    dt = float(model.dt)
    f = batched_terms(space, objective, model)
    per_eval = len(scenarios) * n_roads * n_steps * dt
    held = (HeldOut(model, scenarios, space, objective, seed, *heldout)
            if heldout is not None else None)
    opts = {"seed": seed + 1, "verbose": -9, "maxiter": generations}  # cma: seed 0 = clock
    if popsize is not None:
        opts["popsize"] = popsize
    if space.size > CMA_DIAGONAL_ABOVE:
        opts["CMA_diagonal"] = True
    es = cma.CMAEvolutionStrategy(space.from_controller(model.controller), sigma0, opts)
    pop = es.popsize
    log = _Log("cma-es", generations * pop, held, heldout_every, progress, time_budget)
    lam = np.zeros(len(CONSTRAINTS))
    try:
        for g in range(generations):
            U = np.asarray(es.ask())
            terms = f(jnp.asarray(U), _roads(seed, 0 if fixed_roads else g, scenarios, n_roads,
                                             n_steps, dt, model.vehicle.delay_steps), lam)
            loss = np.asarray(terms["loss"])
            es.tell(list(U), list(np.where(np.isfinite(loss), loss, NAN_LOSS)))
            mean_terms = {k: float(np.mean(v)) for k, v in terms.items()}
            mean_terms.update({f"lambda_{c}": float(x) for c, x in zip(CONSTRAINTS, lam)})
            lam = np.asarray(objective.update_multipliers(lam, mean_terms))
            if log.add(g, (g + 1) * pop, (g + 1) * pop * per_eval, np.asarray(es.mean),
                       mean_terms, g + 1 == generations):
                break
    finally:
        log.bar.close()
    u = np.asarray(es.mean)
    return finish(TuneResult(vic=space.to_controller(jnp.asarray(u), model.controller), u=u,
                             history=log.rows, multipliers=lam), held, objective)
