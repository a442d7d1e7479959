#!/usr/bin/env python3
"""A straightforward NumPy version of kairos's default 50 s pendulum run, for comparison
with `cargo bench -p kairos-core --bench sim` ("sim pendulum 50 s").

Same model and numbers as kairos-core: torsional pendulum (paper Example 1), classical RK4 at
1 ms with the input held between samples (ZOH), the paper's self-triggering rule (eq. 35/36,
delta = 0.7, lambda = 0.1, intervals rounded to the 0.05 s grid) and the normalised nested
critic learning on held data at every sample (core/src/critic.rs). The trigger constants N and
rho are taken from `kairos sim --json` (its `constants` object) when the binary is there, else
the values it printed when this script was written.

Usage: python3 bench/numpy_sim.py [--kairos target/release/kairos] [--runs 5]
Prints the result of one run (compare with `kairos sim --json`) and the median wall time.
"""

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import time

import numpy as np

# Torsional pendulum (paper Example 1; Plant::pendulum in core/src/plant.rs):
# x1' = x2, x2' = -A sin x1 - B x2 + C u.
MASS, LEN, FD, GRAV = 1.0 / 3.0, 2.0 / 3.0, 0.2, 9.8
J = 4.0 / 3.0 * MASS * LEN * LEN
A, B, C = MASS * GRAV * LEN / J, FD / J, 1.0 / J
X0 = np.array([1.0, -1.0])
W0 = np.array([0.502, -0.489, 0.012])
L_C, L_EPS, GAMMA = 0.4, 0.4, 0.5
LAMBDA, DELTA, PERIOD = 0.1, 0.7, 0.05
DT, T_END = 1e-3, 50.0

# What `kairos sim --json` printed for the default pendulum run (fallback only).
FALLBACK = {"n_diag": [1015.3513232271927, 3107.974216697512], "rho_coef": 3518.1958531780756}


def f(x):
    return np.array([x[1], -A * np.sin(x[0]) - B * x[1]])


G = np.array([0.0, C])


def xdot(x, u):
    return f(x) + G * u


def running_cost(x, u):
    return float(x @ x + u * u)


def rk4(x, u, dt):
    """One RK4 step; returns the new state and the stage-weighted cost (as core/src/sim.rs)."""
    k1 = xdot(x, u)
    t2 = x + 0.5 * dt * k1
    k2 = xdot(t2, u)
    t3 = x + 0.5 * dt * k2
    k3 = xdot(t3, u)
    t4 = x + dt * k3
    k4 = xdot(t4, u)
    cost = running_cost(x, u) + 2.0 * running_cost(t2, u) + 2.0 * running_cost(t3, u) + running_cost(t4, u)
    return x + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4), cost * dt / 6.0


def grad_sigma(x):
    """d sigma / dx for sigma = [x1^2, x1 x2, x2^2] (rows: terms)."""
    return np.array([[2.0 * x[0], 0.0], [x[1], x[0]], [0.0, 2.0 * x[1]]])


def control(w, x):
    """u = -1/2 R^-1 g^T grad_sigma^T W (eq. 23), R = 1."""
    return -0.5 * float(G @ (grad_sigma(x).T @ w))


def learn(w, eps_m, x, u, duration):
    """The nested law (eqs. 16-17) with theta/(1+theta^T theta)^2, Euler steps <= 1 ms."""
    theta = grad_sigma(x) @ xdot(x, u)
    norm = 1.0 / (1.0 + theta @ theta) ** 2
    cost = running_cost(x, u)
    steps = max(1, math.ceil(duration / DT))
    h = duration / steps
    for _ in range(steps):
        wt = float(w @ theta)
        e_c = cost + wt
        sgn = float(np.sign(e_c))  # sgn(W~^T theta) ~ -sgn(e_c)
        gain = -L_C * (e_c - eps_m + GAMMA * sgn) * norm
        w = w + h * gain * theta
        eps_m = eps_m - h * L_EPS * wt
    return w, eps_m


def paper_steps(x, n_diag, rho_coef):
    """Eq. 36 rounded to the 0.05 s grid (at least one period), in 1 ms steps."""
    c = float(x @ (n_diag * x)) / (rho_coef * float(x @ x))
    d = math.log1p(LAMBDA * DELTA * c) / LAMBDA
    per = max(1, math.floor(PERIOD / DT + 0.5))
    return max(1, math.floor(d / PERIOD + 0.5)) * per


def simulate(n_diag, rho_coef):
    end = round(T_END / DT)
    x, w, eps_m = X0.copy(), W0.copy(), 0.0
    step, samples, cost = 0, 0, 0.0
    last = None
    while step < end:
        t = step * DT
        x_k = x.copy()
        if last is not None:
            w, eps_m = learn(w, eps_m, last[1], last[2], t - last[0])
        u = control(w, x_k)
        samples += 1
        nxt = min(step + paper_steps(x_k, n_diag, rho_coef), end)
        last = (t, x_k, u)
        while step < nxt:
            x, c = rk4(x, u, DT)
            cost += c
            step += 1
    return {"samples": samples, "cost": cost, "weights": w.tolist(), "final_state": x.tolist()}


def kairos_reference(path):
    if not os.path.exists(path):
        return None
    out = subprocess.run([path, "sim", "--plant", "pendulum", "--json"], capture_output=True, text=True, check=True)
    return json.loads(out.stdout)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--kairos", default=os.path.join(os.path.dirname(__file__), "..", "target", "release", "kairos"))
    ap.add_argument("--runs", type=int, default=5)
    args = ap.parse_args()
    ref = kairos_reference(args.kairos)
    consts = ref["constants"] if ref else FALLBACK
    n_diag, rho = np.array(consts["n_diag"]), float(consts["rho_coef"])
    result = simulate(n_diag, rho)
    print(f"numpy {np.__version__}, python {sys.version.split()[0]}")
    print(f"numpy run: samples {result['samples']}, cost {result['cost']:.6f}, weights {np.round(result['weights'], 6).tolist()}")
    if ref:
        print(f"kairos   : samples {ref['samples']}, cost {ref['cost']:.6f}, weights {np.round(ref['weights'], 6).tolist()}")
        print(f"relative cost difference {abs(result['cost'] - ref['cost']) / ref['cost']:.1e}")
    times = []
    for _ in range(args.runs):
        t0 = time.perf_counter()
        simulate(n_diag, rho)
        times.append(time.perf_counter() - t0)
    med = statistics.median(times)
    print(f"50 s pendulum sim (RK4 1 ms, paper trigger, nested critic): median {med * 1e3:.1f} ms over {args.runs} runs "
          f"(min {min(times) * 1e3:.1f}, max {max(times) * 1e3:.1f})")


if __name__ == "__main__":
    main()
