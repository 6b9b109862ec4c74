"""Usage models: how each virtual customer splits its mileage over the situations (METHOD.md §7)."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt


def draw_usage(
    model: str,
    mean_percent: npt.ArrayLike,
    n_customers: int,
    rng: np.random.Generator,
    *,
    concentration: float = 20.0,
    survey_rows: npt.ArrayLike | None = None,
) -> npt.NDArray[np.float64]:
    """Draw the usage shares of ``n_customers`` virtual customers.

    Parameters
    ----------
    model : {"dirichlet", "survey"}
        ``dirichlet``: shares ~ Dirichlet(α₀ · mean shares), roadload's own model for datasets
        that hold only the mean table. ``survey``: each customer takes one individual survey
        answer, drawn uniformly with replacement.
    mean_percent : array_like, shape (k,)
        Mean share of mileage per situation, percent (used by ``dirichlet``).
    n_customers : int
        M, number of virtual customers.
    rng : numpy.random.Generator
        Source of the draws.
    concentration : float
        α₀ of the Dirichlet model; larger means customers closer to the mean table.
    survey_rows : array_like, shape (respondents, k), optional
        Individual answers in percent (required by ``survey``).

    Returns
    -------
    numpy.ndarray, shape (n_customers, k)
        Shares as fractions; every row sums to 1.

    Notes
    -----
    Situations whose mean share is 0 get share 0 for every customer (a Dirichlet parameter must
    be positive); the others follow Dirichlet(α₀ · p) restricted to them, whose mean is the table.
    """
    mean = np.asarray(mean_percent, dtype=np.float64)
    if model == "dirichlet":
        if mean.ndim != 1 or np.any(mean < 0) or not np.isfinite(mean).all() or mean.sum() <= 0:
            raise ValueError("mean usage must be finite, >= 0 and not all zero")
        p = mean / mean.sum()
        used = p > 0
        if used.all():  # the same draws, without an (M, k) copy
            drawn: npt.NDArray[np.float64] = rng.dirichlet(concentration * p, size=n_customers)
            return drawn
        shares = np.zeros((n_customers, mean.size))
        shares[:, used] = rng.dirichlet(concentration * p[used], size=n_customers)
        return shares
    if model == "survey":
        if survey_rows is None:
            raise ValueError("usage model 'survey' needs survey rows")
        rows = np.asarray(survey_rows, dtype=np.float64)
        fractions = rows / rows.sum(axis=1, keepdims=True)
        pick = rng.integers(0, rows.shape[0], size=n_customers)
        out: npt.NDArray[np.float64] = fractions[pick]
        return out
    raise ValueError(f"unknown usage model {model!r}; use 'dirichlet' or 'survey'")
