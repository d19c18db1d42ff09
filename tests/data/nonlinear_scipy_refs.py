"""Reference values for tests/nonlinear.rs (TrustRegionReflective vs SciPy).

Runs scipy.optimize.least_squares(method='trf', tr_solver='exact', x_scale=1.0,
ftol=xtol=gtol=1e-8 (defaults)) with analytic Jacobians on the Moré-Garbow-Hillstrom (1981)
test problems, with finite boxes (the Rust solvers always have finite bounds, and Coleman-Li
scaling depends on them). Prints Rust constants to paste into the test.

Usage: python3 -m venv /tmp/venv && /tmp/venv/bin/pip install scipy numpy
       /tmp/venv/bin/python tests/data/nonlinear_scipy_refs.py
"""
import numpy as np
import scipy
from scipy.optimize import least_squares


def rosenbrock(x):
    return np.array([10.0 * (x[1] - x[0] ** 2), 1.0 - x[0]])


def rosenbrock_j(x):
    return np.array([[-20.0 * x[0], 10.0], [-1.0, 0.0]])


def powell(x):
    return np.array([x[0] + 10 * x[1], np.sqrt(5) * (x[2] - x[3]), (x[1] - 2 * x[2]) ** 2,
                     np.sqrt(10) * (x[0] - x[3]) ** 2])


def powell_j(x):
    s5, s10 = np.sqrt(5), np.sqrt(10)
    a = 2 * (x[1] - 2 * x[2])
    b = 2 * s10 * (x[0] - x[3])
    return np.array([[1, 10, 0, 0], [0, 0, s5, -s5], [0, a, -2 * a, 0], [b, 0, 0, -b]], dtype=float)


def freudenstein_roth(x):
    return np.array([-13 + x[0] + ((5 - x[1]) * x[1] - 2) * x[1],
                     -29 + x[0] + ((x[1] + 1) * x[1] - 14) * x[1]])


def freudenstein_roth_j(x):
    return np.array([[1, 10 * x[1] - 3 * x[1] ** 2 - 2], [1, 3 * x[1] ** 2 + 2 * x[1] - 14]])


BEALE_Y = np.array([1.5, 2.25, 2.625])


def beale(x):
    i = np.arange(1, 4)
    return BEALE_Y - x[0] * (1 - x[1] ** i)


def beale_j(x):
    i = np.arange(1, 4)
    return np.column_stack([-(1 - x[1] ** i), x[0] * i * x[1] ** (i - 1)])


BOX_T = 0.1 * np.arange(1, 11)


def box3d(x):
    t = BOX_T
    return np.exp(-t * x[0]) - np.exp(-t * x[1]) - x[2] * (np.exp(-t) - np.exp(-10 * t))


def box3d_j(x):
    t = BOX_T
    return np.column_stack([-t * np.exp(-t * x[0]), t * np.exp(-t * x[1]), -(np.exp(-t) - np.exp(-10 * t))])


# Exponential fit y = a exp(-b t) + c; data from (a, b, c) = (2, 1.3, 0.5) plus a fixed
# deterministic perturbation 0.01 sin(7 t_i) (no random numbers, so Rust reproduces it exactly).
EXP_T = np.linspace(0.0, 4.0, 20)
EXP_Y = 2.0 * np.exp(-1.3 * EXP_T) + 0.5 + 0.01 * np.sin(7.0 * EXP_T)


def expfit(x):
    return x[0] * np.exp(-x[1] * EXP_T) + x[2] - EXP_Y


def expfit_j(x):
    e = np.exp(-x[1] * EXP_T)
    return np.column_stack([e, -x[0] * EXP_T * e, np.ones_like(EXP_T)])


CASES = [
    # name, fun, jac, x0, lower, upper
    ("ROSENBROCK", rosenbrock, rosenbrock_j, [-1.2, 1.0], [-5, -5], [5, 5]),
    ("ROSENBROCK_BOUNDED", rosenbrock, rosenbrock_j, [-1.2, 1.0], [-2, -2], [0.5, 2]),
    ("POWELL", powell, powell_j, [3, -1, 0, 1], [-10] * 4, [10] * 4),
    ("POWELL_BOUNDED", powell, powell_j, [3, -1, 0, 1], [0.1, -10, -10, -10], [10] * 4),
    ("FREUDENSTEIN_ROTH", freudenstein_roth, freudenstein_roth_j, [0.5, -2], [-20, -20], [20, 20]),
    ("FREUDENSTEIN_ROTH_BOUNDED", freudenstein_roth, freudenstein_roth_j, [0.5, -2], [-20, -20], [20, -1]),
    ("BEALE", beale, beale_j, [1, 1], [-4.5, -4.5], [4.5, 4.5]),
    ("BEALE_BOUNDED", beale, beale_j, [1, 1], [-4.5, -4.5], [2.5, 4.5]),
    ("BOX3D", box3d, box3d_j, [0, 10, 20], [0, 5, 0], [2, 15, 30]),
    ("BOX3D_BOUNDED", box3d, box3d_j, [0, 10, 0.5], [0, 5, 0], [2, 15, 0.8]),
    ("EXPFIT", expfit, expfit_j, [1, 1, 0], [0, 0, 0], [5, 5, 1]),
    ("EXPFIT_BOUNDED", expfit, expfit_j, [1, 1, 0], [0, 0, 0], [5, 5, 0.3]),
]

print(f"// scipy {scipy.__version__}, numpy {np.__version__}")
for name, fun, jac, x0, lo, hi in CASES:
    r = least_squares(fun, np.array(x0, float), jac=jac, bounds=(np.array(lo, float), np.array(hi, float)),
                      method="trf", tr_solver="exact", x_scale=1.0)
    xs = ", ".join(repr(float(v)) for v in r.x)
    print(f"// {name}: status {r.status}, nfev {r.nfev}, njev {r.njev}, active {list(r.active_mask)}")
    print(f"const {name}: ([f64; {len(x0)}], f64) = ([{xs}], {float(r.cost)!r});")
