"""The CoUAV paper's two-step energy model, reproduced with scikit-learn (the baseline to beat).

Step 1: kernel ridge regression from a real flight's (flying time, distance) to its energy,
trained on field flights. Step 2: a linear regression from a simulated flight's (time,
distance) to the real one's. A plan's energy is step 1 applied to step 2's output.
Uncertainty is the spread of held-out (leave-one-out) residuals: kernel ridge gives none.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from sklearn.compose import TransformedTargetRegressor
from sklearn.kernel_ridge import KernelRidge
from sklearn.linear_model import LinearRegression
from sklearn.model_selection import GridSearchCV, KFold, LeaveOneOut, cross_val_predict
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import StandardScaler

from couav.energy.estimators import Prediction
from couav.errors import ValidationError

ALPHAS = (1e-3, 1e-2, 1e-1, 1.0)
GAMMAS = (0.01, 0.1, 0.5, 1.0)


def _check(X: np.ndarray, y: np.ndarray, what: str) -> tuple[np.ndarray, np.ndarray]:
    X, y = np.asarray(X, float), np.asarray(y, float)
    if X.ndim != 2 or X.shape[1] != 2 or len(X) != len(y):
        raise ValidationError(f"{what}: need (n, 2) features (time, distance) and n targets")
    ok = np.all(np.isfinite(X), axis=1) & np.all(np.isfinite(y.reshape(len(y), -1)), axis=1)
    if ok.sum() < 3:
        raise ValidationError(
            f"{what}: need at least 3 flights with time, distance and energy, got {int(ok.sum())}"
        )
    return X[ok], y[ok]


@dataclass
class PaperModel:
    kernel: str = "rbf"
    energy_model: object = None
    sim_to_real: LinearRegression | None = None
    energy_sigma_j: float = float("nan")  # held-out RMS residual of step 1
    map_sigma: tuple[float, float] = (
        0.0,
        0.0,
    )  # held-out RMS residual of step 2 (time s, distance m)
    cv: str = ""
    heldout_pred_j: np.ndarray | None = None
    notes: list[str] = field(default_factory=list)

    # -- step 1 -------------------------------------------------------------------------------
    def fit_energy(self, time_s, distance_m, energy_j, groups=None) -> PaperModel:
        """Kernel ridge E = f(T, D); hyper-parameters chosen by inner cross-validation."""
        X, y = _check(
            np.column_stack([time_s, distance_m]), np.asarray(energy_j), "paper model step 1"
        )
        est = self._estimator(len(y))
        self.energy_model = est.fit(X, y)
        # held-out residuals: leave one flight out (or one group, when flights share a group)
        outer = LeaveOneOut() if groups is None else _GroupFolds(np.asarray(groups)[: len(y)])
        pred = cross_val_predict(self._estimator(len(y) - 1), X, y, cv=outer)
        self.energy_sigma_j = float(np.sqrt(np.mean((pred - y) ** 2)))
        self.heldout_pred_j = pred
        self.cv = "leave-one-flight-out" if groups is None else "leave-one-group-out"
        return self

    def _estimator(self, n: int):
        # both features and the target are standardised, so alpha and gamma mean the same in J or kJ
        inner = KFold(5, shuffle=True, random_state=0) if n >= 8 else LeaveOneOut()
        grid = {"kernelridge__alpha": list(ALPHAS)}
        if self.kernel in ("rbf", "laplacian"):
            grid["kernelridge__gamma"] = list(GAMMAS)
        pipe = make_pipeline(StandardScaler(), KernelRidge(kernel=self.kernel))
        search = GridSearchCV(pipe, grid, cv=inner, scoring="neg_mean_squared_error")
        return TransformedTargetRegressor(regressor=search, transformer=StandardScaler())

    # -- step 2 -------------------------------------------------------------------------------
    def fit_sim_to_real(
        self, sim_time_s, sim_distance_m, real_time_s, real_distance_m
    ) -> PaperModel:
        Xs = np.column_stack([sim_time_s, sim_distance_m]).astype(float)
        Yr = np.column_stack([real_time_s, real_distance_m]).astype(float)
        Xs, Yr = _check(Xs, Yr, "paper model step 2")
        self.sim_to_real = LinearRegression().fit(Xs, Yr)
        if len(Xs) >= 3:
            pred = cross_val_predict(LinearRegression(), Xs, Yr, cv=LeaveOneOut())
            self.map_sigma = tuple(float(v) for v in np.sqrt(np.mean((pred - Yr) ** 2, axis=0)))  # type: ignore
        return self

    # -- prediction -------------------------------------------------------------------------------
    def predict_real(self, time_s, distance_m) -> list[Prediction]:
        if self.energy_model is None:
            raise ValidationError(
                "paper model: step 1 (energy from time and distance) is not fitted"
            )
        X = np.column_stack([np.atleast_1d(time_s), np.atleast_1d(distance_m)]).astype(float)
        return [Prediction(float(v), self.energy_sigma_j) for v in self.energy_model.predict(X)]

    def map_sim(self, sim_time_s, sim_distance_m) -> np.ndarray:
        X = np.column_stack([np.atleast_1d(sim_time_s), np.atleast_1d(sim_distance_m)]).astype(
            float
        )
        if self.sim_to_real is None:
            return X
        return self.sim_to_real.predict(X)

    def predict_from_sim(self, sim_time_s, sim_distance_m) -> list[Prediction]:
        real = self.map_sim(sim_time_s, sim_distance_m)
        out = self.predict_real(real[:, 0], real[:, 1])
        # the map's own error, carried through the local slope of step 1 (finite differences)
        st, sd = self.map_sigma
        if st or sd:
            e0 = np.array([p.value for p in out])
            et = np.array([p.value for p in self.predict_real(real[:, 0] + 1.0, real[:, 1])]) - e0
            ed = np.array([p.value for p in self.predict_real(real[:, 0], real[:, 1] + 1.0)]) - e0
            for p, a, b in zip(out, et, ed):
                p.sigma = float(np.sqrt(p.sigma**2 + (a * st) ** 2 + (b * sd) ** 2))
        return out


class _GroupFolds:
    def __init__(self, groups) -> None:
        self.groups = np.asarray(groups)

    def split(self, X, y=None, groups=None):
        for g in np.unique(self.groups):
            yield np.flatnonzero(self.groups != g), np.flatnonzero(self.groups == g)

    def get_n_splits(self, X=None, y=None, groups=None):
        return len(np.unique(self.groups))
