"""The estimator's unknowns: the beacon's position, and for RSS the path-loss parameters not known.

The state is θ = [north_m, east_m] for range input and for RSS with P0 and n known; for RSS with
a prior spread > 0 on P0 and/or n (:class:`companion.maths.measurement.RssModel`) it is
θ = [north_m, east_m, P0_dbm?, n?], the unknown parameters in that order. :class:`StateModel`
puts the measurement model behind that state: predictions, Jacobians (N, p), the Gaussian prior
of the parameters in information form, the box the state must stay in (the search area plus a
margin, and physical bounds on P0 and n) and the position's marginal of an information matrix
(Schur complement). With no parameter unknown every call is the model's own, so the 2-D
estimator's arithmetic is unchanged bit for bit.

:func:`profile_params` gives, for many candidate positions at once, the path-loss parameters
that explain the data best at each (closed form: z is linear in P0 and n), which is what the
multi-start seeds from.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike

from companion.estimation.types import FloatArray
from companion.maths.measurement import (
    RSS_ABSOLUTE_MAX_DBM,
    RSS_ABSOLUTE_MIN_DBM,
    MeasurementKind,
    MeasurementModel,
    RssModel,
    horizontal_range_from_slant,
)

__all__ = [
    "BILINEAR_DIM",
    "PATH_LOSS_EXPONENT_BOUNDS",
    "AreaBox",
    "PathLossParam",
    "Prior",
    "StateModel",
    "as_state",
    "bilinear_row",
    "bilinear_terms",
    "position_information",
    "profile_params",
    "profiled_costs",
    "split_prior",
]

PathLossParam = Literal["p0", "n"]

#: The prior as the solver takes it: (Λ, η, c) of cost = θᵀΛθ − 2ηᵀθ + c, or (Λ, η, c, M) with
#: the bilinear term u(θ)ᵀ M u(θ) / σ² of readings folded in with n unknown
#: (:func:`bilinear_row`; None or absent: no such term).
Prior = tuple[FloatArray, FloatArray, float] | tuple[FloatArray, FloatArray, float, FloatArray | None]

#: Size of u(θ) = (1, P0, n, n·north, n·east).
BILINEAR_DIM = 5

#: (north_min, north_max, east_min, east_max) in metres: where the estimate may lie.
AreaBox = tuple[float, float, float, float]

#: Bounds of an estimated path-loss exponent, those of ``measurement.rss.path_loss_exponent``:
#: measured environments lie within 1.5-6 (corridors below 2, dense foliage and rubble near 5).
PATH_LOSS_EXPONENT_BOUNDS = (0.5, 6.0)


def position_information(info: FloatArray) -> FloatArray:
    """The position's information with the other unknowns marginalised (Schur complement).

    I_pos = I_xx − I_xq I_qq⁻¹ I_qx; the inverse of the position block of I⁻¹. ``info`` itself
    when the state is the position only.
    """
    if info.shape == (2, 2):
        return info
    ixx, ixq, iqq = info[:2, :2], info[:2, 2:], info[2:, 2:]
    out = ixx - ixq @ np.linalg.solve(iqq, ixq.T)
    return np.asarray(0.5 * (out + out.T), dtype=np.float64)


@dataclass(frozen=True, slots=True, eq=False)
class StateModel:
    """The measurement model seen from the state θ = [north, east, unknown path-loss parameters].

    ``free``: the estimated parameters ("p0", "n", in that order), empty for range input or RSS
    with both known. ``lower``/``upper``: the box θ must stay in (None: unbounded); the position
    part is the search area plus its margin, the parameters' part physical bounds.
    """

    model: MeasurementModel
    free: tuple[PathLossParam, ...] = ()
    lower: FloatArray | None = None
    upper: FloatArray | None = None

    @classmethod
    def of(cls, model: MeasurementModel, *, area: AreaBox | None = None) -> StateModel:
        """The state for ``model``: P0 / n are unknowns when their prior spread is > 0."""
        free: tuple[PathLossParam, ...] = ()
        if isinstance(model, RssModel):
            if model.unknown_p0:
                free += ("p0",)
            if model.unknown_path_loss_exponent:
                free += ("n",)
        if area is None and not free:
            return cls(model, free)
        n_min, n_max, e_min, e_max = area if area is not None else (-math.inf, math.inf) * 2
        lo, hi = [n_min, e_min], [n_max, e_max]
        for name in free:
            bounds = (
                (RSS_ABSOLUTE_MIN_DBM, RSS_ABSOLUTE_MAX_DBM) if name == "p0" else PATH_LOSS_EXPONENT_BOUNDS
            )
            lo.append(bounds[0])
            hi.append(bounds[1])
        return cls(model, free, np.array(lo, dtype=np.float64), np.array(hi, dtype=np.float64))

    # -- what the solver needs ----------------------------------------------------------------

    @property
    def dim(self) -> int:
        return 2 + len(self.free)

    @property
    def kind(self) -> MeasurementKind:
        return self.model.kind

    @property
    def sigma(self) -> float:
        return self.model.sigma

    @property
    def max_range_m(self) -> float:
        return self.model.max_range_m

    @property
    def bounded(self) -> bool:
        return self.lower is not None

    def regulariser(self) -> FloatArray:
        """μ on the position (the weak "within max range" prior, μ = 1/max_range²), 0 elsewhere:
        the parameters have their own proper prior."""
        mu = 1.0 / self.model.max_range_m**2
        if not self.free:
            return mu * np.eye(2)
        out = np.zeros((self.dim, self.dim))
        out[0, 0] = out[1, 1] = mu
        return out

    def params(self, theta: FloatArray) -> tuple[float, float]:
        """(P0, n) at θ: the estimated ones from θ, the known ones from the model."""
        model = self.model
        if not isinstance(model, RssModel):
            raise TypeError("only an RSS model has path-loss parameters")
        p0, n = model.p0_dbm, model.path_loss_exponent
        for i, name in enumerate(self.free):
            if name == "p0":
                p0 = float(theta[2 + i])
            else:
                n = float(theta[2 + i])
        return p0, n

    def nominal(self) -> FloatArray:
        """The prior means of the estimated parameters, shape (p − 2,)."""
        model = self.model
        if not isinstance(model, RssModel):
            return np.zeros(0)
        values = {"p0": model.p0_dbm, "n": model.path_loss_exponent}
        return np.array([values[name] for name in self.free], dtype=np.float64)

    def spreads(self) -> FloatArray:
        """The prior 1-σ spreads of the estimated parameters, shape (p − 2,)."""
        model = self.model
        if not isinstance(model, RssModel):
            return np.zeros(0)
        values = {"p0": model.p0_spread_db, "n": model.path_loss_exponent_spread}
        return np.array([values[name] for name in self.free], dtype=np.float64)

    def param_prior(self) -> Prior:
        """The parameters' Gaussian prior as (Λ, η, c): Σ ((q − q_nom) / spread)²."""
        p = self.dim
        lam, eta = np.zeros((p, p)), np.zeros(p)
        c = 0.0
        for i, (nom, spread) in enumerate(zip(self.nominal(), self.spreads(), strict=True)):
            w = 1.0 / (spread * spread)
            lam[2 + i, 2 + i] = w
            eta[2 + i] = w * nom
            c += w * nom * nom
        return lam, eta, c

    def with_position(self, theta: FloatArray, position_ne: FloatArray) -> FloatArray:
        """θ with its position replaced (the parameters kept)."""
        if not self.free:
            return np.asarray(position_ne, dtype=np.float64)
        return np.concatenate((np.asarray(position_ne, dtype=np.float64), theta[2:]))

    def initial(self, position_ne: ArrayLike) -> FloatArray:
        """θ at a position with the parameters at their prior means."""
        return np.concatenate((np.asarray(position_ne, dtype=np.float64), self.nominal()))

    def clip(self, theta: FloatArray) -> FloatArray:
        """θ moved into the box (unchanged, bit for bit, when inside it)."""
        if self.lower is None or self.upper is None:
            return theta
        return np.asarray(np.clip(theta, self.lower, self.upper), dtype=np.float64)

    def at(self, theta: FloatArray) -> MeasurementModel:
        """The measurement model with the parameters of θ (the model itself if none is estimated)."""
        model = self.model
        if not self.free or not isinstance(model, RssModel):
            return model
        return model.with_path_loss(*self.params(theta))

    def predict(self, sensor_ned: FloatArray, theta: FloatArray) -> float:
        if not self.free:
            return self.model.predict(sensor_ned, theta)
        return float(self.predict_many(np.asarray(sensor_ned, dtype=np.float64)[None, :], theta)[0])

    def predict_many(self, sensors_ned: FloatArray, theta: FloatArray) -> FloatArray:
        model = self.model
        if not self.free or not isinstance(model, RssModel):
            return model.predict_many(sensors_ned, theta)
        return model.predict_with(sensors_ned, theta[:2], *self.params(theta))

    def jacobian(self, sensor_ned: FloatArray, theta: FloatArray) -> FloatArray:
        if not self.free:
            return self.model.jacobian(sensor_ned, theta)
        return self.jacobian_many(np.asarray(sensor_ned, dtype=np.float64)[None, :], theta)[0]

    def jacobian_many(self, sensors_ned: FloatArray, theta: FloatArray) -> FloatArray:
        """∂h/∂θ, shape (N, p)."""
        model = self.model
        if not self.free or not isinstance(model, RssModel):
            return model.jacobian_many(sensors_ned, theta)
        full = model.jacobian_full_many(sensors_ned, theta[:2], *self.params(theta))
        cols = [0, 1] + [2 if name == "p0" else 3 for name in self.free]
        return np.asarray(full[:, cols], dtype=np.float64)

    def horizontal_radius(self, sensor_ned: FloatArray, z: float, theta: FloatArray | None) -> float:
        """Horizontal range that ``z`` implies from ``sensor_ned`` (parameters of θ, or nominal)."""
        model = self.model if theta is None else self.at(theta)
        return horizontal_range_from_slant(model.to_range(float(z)), float(sensor_ned[2]))

    def mean_horizontal_radius(self, sensors: FloatArray, z: FloatArray, theta: FloatArray | None) -> float:
        """Mean of :meth:`horizontal_radius` over readings (vectorised with a path-loss unknown;
        reading by reading otherwise, the 2-D estimator's arithmetic)."""
        model = self.model
        if not self.free or not isinstance(model, RssModel):
            radii = [self.horizontal_radius(sk, float(zk), theta) for sk, zk in zip(sensors, z, strict=True)]
            return float(np.mean(radii))
        p0, n = (model.p0_dbm, model.path_loss_exponent) if theta is None else self.params(theta)
        slant = model.d0_m * 10.0 ** ((p0 - z) / (10.0 * n))
        d2 = slant * slant - sensors[:, 2] ** 2
        return float(np.mean(np.sqrt(np.maximum(d2, 0.0))))


def as_state(model: MeasurementModel | StateModel) -> StateModel:
    """``model`` as a state model (position only, unbounded, for a bare measurement model)."""
    return model if isinstance(model, StateModel) else StateModel(model)


def split_prior(prior: Prior) -> tuple[FloatArray, FloatArray, float, FloatArray | None]:
    """(Λ, η, c, M or None) of a 3- or 4-element prior."""
    if len(prior) == 3:
        return prior[0], prior[1], prior[2], None
    return prior[0], prior[1], prior[2], prior[3]


def bilinear_terms(state: StateModel, theta: FloatArray) -> tuple[FloatArray, FloatArray]:
    """u(θ) = (1, P0, n, n·north, n·east) and its Jacobian ∂u/∂θ, shape (5, p) (n unknown)."""
    p0, n = state.params(theta)
    u = np.array([1.0, p0, n, n * theta[0], n * theta[1]])
    du = np.zeros((BILINEAR_DIM, state.dim))
    du[3, 0] = du[4, 1] = n
    for i, name in enumerate(state.free):
        if name == "p0":
            du[1, 2 + i] = 1.0
        else:
            du[2, 2 + i] = 1.0
            du[3, 2 + i] = theta[0]
            du[4, 2 + i] = theta[1]
    return u, du


def bilinear_row(state: StateModel, sensor_ned: FloatArray, z: float, x_lin: FloatArray) -> FloatArray:
    """A reading folded in exactly in P0 and n, linearised in the position only (n unknown).

    σ·e = z − P0 + n·L(x) with L(x) = 10 log10(r(x)/d0) ≈ L0 + gᵀ(x − x_lin), g = ∇L(x_lin)
    = (10 / ln 10) Δ / r²; that is σ·e = aᵀ u(θ) with a = (z, −1, L0 − gᵀx_lin, g_n, g_e) and
    u(θ) = (1, P0, n, n·north, n·east). Summed, Σ w aaᵀ = M is the prior's bilinear term: the
    readings' cost, exact in the path loss (whose coupling n·L with the range is what a
    linearisation in all of θ gets wrong while n is still loose).
    """
    model = state.model
    if not isinstance(model, RssModel):
        raise TypeError("only an RSS model has a bilinear term")
    delta = x_lin[:2] - sensor_ned[:2]
    r2 = float(delta @ delta + sensor_ned[2] ** 2)
    r2 = max(r2, 1e-12)
    l0 = 10.0 * math.log10(math.sqrt(r2) / model.d0_m)
    g = (10.0 / math.log(10.0)) * delta / r2
    return np.array([z, -1.0, l0 - float(g @ x_lin[:2]), g[0], g[1]])


def profile_params(
    state: StateModel, sensors: FloatArray, z: FloatArray, positions: FloatArray, prior: Prior
) -> FloatArray:
    """The best path-loss parameters at each of ``positions`` (G, 2): states θ, shape (G, p).

    z is linear in the unknown parameters q at a fixed position x: z ≈ c(x) + B(x) q with
    B's columns 1 (P0) and −10 log10(r/d0) (n). Minimising the plain (not Huber) squared
    residuals plus the prior θᵀΛθ − 2ηᵀθ + c over q is the linear solve
    (BᵀB/σ² + Λ_qq) q = Bᵀ(z − c)/σ² + η_q − Λ_qx x, clipped to the parameters' bounds (the
    prior's bilinear term, quadratic in q at a fixed x, joins the same solve).
    For a position-only state the positions are returned as they are.
    """
    return _profile(state, sensors, z, positions, prior)[0]


def profiled_costs(
    state: StateModel, sensors: FloatArray, z: FloatArray, positions: FloatArray, prior: Prior,
    huber_k: float,
) -> tuple[FloatArray, FloatArray]:
    """:func:`profile_params` and the cost (Huber on normalised residuals + prior) at each state,
    vectorised over the positions: (θ (G, p), cost (G,)). Needs a path-loss unknown."""
    thetas, loss = _profile(state, sensors, z, positions, prior)
    model = state.model
    if loss is None or not isinstance(model, RssModel):
        raise ValueError("profiled_costs needs a state with a path-loss unknown")
    p0 = np.full(len(thetas), model.p0_dbm)
    n = np.full(len(thetas), model.path_loss_exponent)
    for i, name in enumerate(state.free):
        if name == "p0":
            p0 = thetas[:, 2 + i]
        else:
            n = thetas[:, 2 + i]
    e = np.abs(z[None, :] - (p0[:, None] - n[:, None] * loss)) / state.sigma
    rho = np.where(e <= huber_k, e * e, 2.0 * huber_k * e - huber_k * huber_k)
    lam, eta, c, mb = split_prior(prior)
    prior_cost = np.einsum("gi,ij,gj->g", thetas, lam, thetas) - 2.0 * thetas @ eta + c
    if mb is not None:
        u = np.stack((np.ones(len(thetas)), p0, n, n * thetas[:, 0], n * thetas[:, 1]), axis=1)
        prior_cost = prior_cost + np.einsum("gi,ij,gj->g", u, mb, u) / state.sigma**2
    return thetas, rho.sum(axis=1) + prior_cost


def _profile(
    state: StateModel, sensors: FloatArray, z: FloatArray, positions: FloatArray, prior: Prior
) -> tuple[FloatArray, FloatArray | None]:
    """(θ at each position, the loss 10 log10(r/d0) (G, N) or None for a position-only state)."""
    pos = np.asarray(positions, dtype=np.float64)
    model = state.model
    if not state.free or not isinstance(model, RssModel):
        return pos, None
    lam, eta, _, mb = split_prior(prior)
    g = len(pos)
    m = len(state.free)
    delta = pos[:, None, :] - sensors[None, :, :2]  # (G, N, 2)
    r = np.sqrt(np.einsum("gnk,gnk->gn", delta, delta) + sensors[None, :, 2] ** 2)
    loss = 10.0 * np.log10(np.maximum(r, 1e-6) / model.d0_m)  # (G, N)
    base = np.zeros_like(loss)
    cols = []
    if "p0" in state.free:
        cols.append(np.ones_like(loss))
    else:
        base += model.p0_dbm
    if "n" in state.free:
        cols.append(-loss)
    else:
        base -= model.path_loss_exponent * loss
    b = np.stack(cols, axis=2)  # (G, N, m)
    inv_var = 1.0 / state.sigma**2
    a = np.einsum("gnm,gnk->gmk", b, b) * inv_var + lam[None, 2:, 2:]
    rhs = (
        np.einsum("gnm,gn->gm", b, z[None, :] - base) * inv_var
        + eta[None, 2:]
        - pos @ lam[2:, :2].T
    )
    if mb is not None:
        # the bilinear term at a fixed position is quadratic in q: u = u0 + B q
        bq = np.zeros((g, BILINEAR_DIM, m))
        for i, name in enumerate(state.free):
            if name == "p0":
                bq[:, 1, i] = 1.0
            else:
                bq[:, 2, i] = 1.0
                bq[:, 3, i] = pos[:, 0]
                bq[:, 4, i] = pos[:, 1]
        u0 = np.zeros((g, BILINEAR_DIM))
        u0[:, 0] = 1.0
        if "p0" not in state.free:
            u0[:, 1] = model.p0_dbm
        a = a + np.einsum("gim,ij,gjk->gmk", bq, mb, bq) * inv_var
        rhs = rhs - np.einsum("gim,ij,gj->gm", bq, mb, u0) * inv_var
    q = np.linalg.solve(a, rhs[..., None])[..., 0]
    out = np.empty((g, 2 + m))
    out[:, :2] = pos
    out[:, 2:] = q
    if state.lower is not None and state.upper is not None:
        out[:, 2:] = np.clip(out[:, 2:], state.lower[2:], state.upper[2:])
    return out, loss
