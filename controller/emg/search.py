"""The EMG fit's search methods (section 6.2.2), each over ``fitting.Problem``'s unit box until
its budget of evaluations is spent or ``seen(u, cost)`` says the target is met:

- ``lbfgs`` (the default): L-BFGS-B (scipy) on ``Problem.value_and_gradient``, its one-muscle
  probes on ``threads``; deterministic;
- ``cma``: CMA-ES (the ``cma`` package), each generation on ``threads``;
- ``ga``: the dissertation's steps 4-8, every parameter moved by (rand - 0.5) Span, the move kept
  if the cost falls;
- ``anneal``: ``scipy.optimize.dual_annealing`` (CEINMS's calibration method).
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np

CMA_SIGMA0 = 0.15
GA_SPAN = 0.1  # step 4's Span, in the unit box


class _Stop(Exception):
    pass


def run_lbfgs(prob, budget: int, seed: int, threads: int, seen, start_cost: float) -> None:
    from scipy import optimize

    with ThreadPoolExecutor(max_workers=threads) as pool:
        def f(u):
            if prob.evaluations >= budget:
                raise _Stop
            c, g = prob.value_and_gradient(u, pool)
            if seen(u, c):
                raise _Stop
            return c, g

        try:
            optimize.minimize(f, prob.u0, jac=True, method="L-BFGS-B", bounds=[(0.0, 1.0)] * prob.dim,
                              options={"maxiter": 1_000_000, "maxfun": 1_000_000})
        except _Stop:
            pass


def run_cma(prob, budget: int, seed: int, threads: int, seen, start_cost: float) -> None:
    import cma

    es = cma.CMAEvolutionStrategy(prob.u0, CMA_SIGMA0, {"bounds": [0.0, 1.0], "seed": seed + 1, "verbose": -9,
                                                        "maxfevals": budget})
    done = False
    with ThreadPoolExecutor(max_workers=threads) as pool:
        while not es.stop() and not done and prob.evaluations < budget:
            xs = es.ask()
            costs = list(pool.map(prob, xs))
            for x, c in zip(xs, costs):
                done = seen(x, c) or done
            es.tell(xs, costs)


def run_ga(prob, budget: int, seed: int, threads: int, seen, start_cost: float) -> None:
    rng = np.random.default_rng(seed)
    current_u, current = prob.u0.copy(), start_cost
    while prob.evaluations < budget:
        u = np.clip(current_u + (rng.random(prob.dim) - 0.5) * GA_SPAN, 0.0, 1.0)  # steps 4-5
        c = prob(u)  # steps 6-7 (an invalid set costs INVALID_COST: discarded at step 8)
        if c < current:
            current_u, current = u, c
        if seen(u, c):
            break


def run_anneal(prob, budget: int, seed: int, threads: int, seen, start_cost: float) -> None:
    from scipy import optimize

    def f(u):
        if prob.evaluations >= budget:
            raise _Stop
        c = prob(u)
        if seen(u, c):
            raise _Stop
        return c

    try:
        optimize.dual_annealing(f, bounds=[(0.0, 1.0)] * prob.dim, x0=prob.u0, maxfun=budget, seed=seed)
    except _Stop:
        pass


METHOD_RUNS = {"lbfgs": run_lbfgs, "cma": run_cma, "ga": run_ga, "anneal": run_anneal}
