"""The tests' own continuous quarter car with tyre damping (not the product's discretisation)."""

from __future__ import annotations

import numpy as np
import scipy.signal


def continuous_quarter_car(
    ms: float, mt: float, ks: float, cs: float, kt: float, ct: float
) -> scipy.signal.StateSpace:
    """Continuous quarter car with tyre damping ``ct``.

    Parameters
    ----------
    ms, mt : float
        Sprung and unsprung mass, kg.
    ks, cs : float
        Suspension stiffness (N/m) and damping (N·s/m).
    kt, ct : float
        Tyre stiffness (N/m) and damping (N·s/m).

    Returns
    -------
    scipy.signal.StateSpace
        State ``[żs, żt, zs, zt]``, inputs ``[u, u̇]`` (road height m, its rate m/s), outputs
        suspension travel, body displacement, body and wheel acceleration (m, m, m/s², m/s²).
    """
    a = np.array(
        [
            [-cs / ms, cs / ms, -ks / ms, ks / ms],
            [cs / mt, -(cs + ct) / mt, ks / mt, -(ks + kt) / mt],
            [1.0, 0.0, 0.0, 0.0],
            [0.0, 1.0, 0.0, 0.0],
        ]
    )
    b = np.array([[0.0, 0.0], [kt / mt, ct / mt], [0.0, 0.0], [0.0, 0.0]])
    c = np.array([[0.0, 0.0, 1.0, -1.0], [0.0, 0.0, 1.0, 0.0], a[0], a[1]])
    d = np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [kt / mt, ct / mt]])
    return scipy.signal.StateSpace(a, b, c, d)
