"""Reference for BENCHMARKS.md: the 4000-episode TGV surfing evaluation in
vectorised numpy (all episodes advanced together, one core), the way a Python
implementation of the paper would do it.

    pip install numpy && python3 bench/numpy_tgv_surf.py

Same physics as rlflow: RK4 at dt = 0.01, 100 substeps per decision, 40
decisions, v = 0.25, U = 0.5, surfing with tau = 2 using the closed-form
exponential of the traceless 2x2 gradient.
"""
import time

import numpy as np

U, V, DT, SUB, DEC, TAU, N = 0.5, 0.25, 0.01, 100, 40, 2.0, 4000


def vel(x, z):
    return -U * np.cos(x) * np.sin(z), U * np.sin(x) * np.cos(z)


def surf_dir(x, z):
    a = U * np.sin(x) * np.sin(z)  # d_x u_x
    b = -U * np.cos(x) * np.cos(z)  # d_z u_x ; A = [[a, b], [-b, -a]]
    # A^2 = (a^2 - b^2) I, so expm(tA) = c I + s A with c, s below.
    d = a * a - b * b
    r = np.sqrt(np.abs(d)) * TAU
    c = np.where(d >= 0, np.cosh(r), np.cos(r))
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.where(r > 1e-12, np.where(d >= 0, np.sinh(r), np.sin(r)) / r * TAU, TAU)
    # last row of expm(tau A): [s * (-b), c + s * (-a)]
    lx, lz = -s * b, c - s * a
    n = np.hypot(lx, lz)
    return lx / n, lz / n


def main():
    rng = np.random.default_rng(0)
    x = rng.uniform(0, 2 * np.pi, N)
    z = rng.uniform(0, 2 * np.pi, N)
    z0 = z.copy()
    t = time.perf_counter()
    for _ in range(DEC):
        px, pz = surf_dir(x, z)
        px, pz = V * px, V * pz
        for _ in range(SUB):
            k1x, k1z = vel(x, z)
            k2x, k2z = vel(x + 0.5 * DT * (k1x + px), z + 0.5 * DT * (k1z + pz))
            k3x, k3z = vel(x + 0.5 * DT * (k2x + px), z + 0.5 * DT * (k2z + pz))
            k4x, k4z = vel(x + DT * (k3x + px), z + DT * (k3z + pz))
            x = x + DT / 6 * (k1x + 2 * k2x + 2 * k3x + k4x + 6 * px)
            z = z + DT / 6 * (k1z + 2 * k2z + 2 * k3z + k4z + 6 * pz)
    wall = time.perf_counter() - t
    score = (z - z0) / (V * DEC * SUB * DT)
    print(f"numpy {np.__version__}: Z/(vT) = {score.mean():.4f} +- {1.96 * score.std(ddof=1) / np.sqrt(N):.4f}, "
          f"{wall:.2f} s for {N} episodes on one core")


if __name__ == "__main__":
    main()
