"""The circumnavigation law of Zhong et al. (paper eqs. 24-40), as pure numpy.

Every function here takes only what an agent knows: its own position, the
target's position and velocity, the phi^alpha it heard from its neighbours and
the parameters.  Nothing reads a clock, a random generator or another agent's
position.

One implementation serves both callers.  :func:`control_batch` evaluates the
law for ``n`` agents at once, each with up to ``m`` neighbour bearings; the
ideal simulator calls it with every agent, an emulated agent with ``n = 1``
through :func:`control`.

Notation (paper, section 4)::

    p_it      = p_i - p_t
    P_alpha   = I - alpha alpha^T
    phi_i^a   = P_alpha p_it / ||P_alpha p_it||                       (24)
    grad V1   = (alpha^T p_it) alpha                                  (28)
    grad V2   = (||P_alpha p_it|| - rho) phi_i^a                      (29)
    grad V3   = 1/||P_alpha p_it|| sum_j gamma_ij (alpha x phi_i^a)   (30)
    gamma_ij  = a_ij xi'(||phi_i^a - phi_j^a||^2)
                (alpha x phi_i^a)^T (phi_i^a - phi_j^a)               (31)
    u_i = -k1 grad V1 - k2 grad V2 + k0 ||P_alpha p_it|| (alpha x phi_i^a)
          - k3 ||P_alpha p_it|| grad V3 + u_t                         (37-40)

Two places where the paper's mathematics needs an engineering decision:

*The barrier entered from outside.*  V3 only counts pairs within range, so a
pair can come into range with ``||phi_i - phi_j|| <= delta`` already (the
paper's own case 1 does).  There ``xi'(x) = -1/(x - delta^2)`` changes sign and
the barrier would attract.  :class:`LogBarrier` therefore evaluates the slope at
``max(x, delta^2 (1 + guard))``: below that threshold the repulsion is held at
its value there (saturated), and it never becomes attractive.  Pairs with
``x <= delta^2`` are reported as barrier violations.

*The target's axis.*  phi^alpha is undefined when ``P_alpha p_it = 0``.  Below
``axis_eps`` the law uses a fixed unit vector orthogonal to alpha instead (the
same one every time), reports ``on_axis``, and so pushes the agent radially off
the axis with ``u2 = k2 rho phi``; the rotation term vanishes there by itself.

Note on eq. (30): it is half of the true gradient of V3 as written in eq. (27),
because each unordered pair appears twice in the double sum; the paper's
eq. (45) carries the compensating factor 2.  We keep the paper's definition
(the control law is defined through it) and the tests check exactly that
relation.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]


class LawInputError(ValueError):
    """A malformed or non-finite input to the law; the message names it."""


class Barrier(Protocol):
    """The scalar function xi of eq. (27) and its derivative.

    ``slope`` must be repulsive (<= 0) and finite for every ``x >= 0``; it
    returns the slope and a boolean mask of pairs whose slope was saturated.
    """

    @property
    def delta(self) -> float: ...  # read-only, so a frozen dataclass satisfies it

    def value(self, x: Array) -> Array: ...

    def slope(self, x: Array) -> tuple[Array, NDArray[np.bool_]]: ...


@dataclass(frozen=True)
class LogBarrier:
    """The paper's xi(x) = -ln(x - delta^2), with a saturating guard.

    Parameters
    ----------
    delta:
        Barrier radius in pseudo-distance ``||phi_i - phi_j||``.
    guard:
        Relative margin: below ``x_s = delta^2 (1 + guard)`` the slope is held
        at ``xi'(x_s) = -1 / (guard delta^2)``.  The value is extended by the
        tangent line there so that ``value`` stays finite and consistent.
    """

    delta: float
    guard: float = 0.25

    def __post_init__(self) -> None:
        if not (np.isfinite(self.delta) and self.delta > 0):
            raise LawInputError(f"law.delta must be a positive number, got {self.delta}")
        if not (np.isfinite(self.guard) and self.guard > 0):
            raise LawInputError(f"law.barrier_guard must be a positive number, got {self.guard}")

    @property
    def threshold(self) -> float:
        """x below which the slope is saturated."""
        return self.delta**2 * (1.0 + self.guard)

    def value(self, x: Array) -> Array:
        x = np.asarray(x, dtype=float)
        xs = self.threshold
        inside = -np.log(np.maximum(x, xs) - self.delta**2)
        # Tangent extension below the threshold: finite, and still decreasing in x.
        return np.where(x >= xs, inside, inside - (x - xs) / (xs - self.delta**2))

    def slope(self, x: Array) -> tuple[Array, NDArray[np.bool_]]:
        x = np.asarray(x, dtype=float)
        saturated = x < self.threshold
        return -1.0 / (np.maximum(x, self.threshold) - self.delta**2), saturated


@dataclass(frozen=True)
class LawParams:
    """Parameters of the law (paper eq. 37-40) and its guards.

    ``alpha`` is normalised on construction (the paper requires ||alpha|| = 1).
    ``u_max`` (m/s) limits ||u||; ``None`` (the paper's law) leaves it free.
    """

    alpha: tuple[float, float, float]
    rho: float
    k0: float
    k1: float
    k2: float
    k3: float
    barrier: Barrier
    u_max: float | None = None
    axis_eps: float = 1e-9
    _axis_fallback: Array = field(init=False, repr=False, compare=False)
    _alpha: Array = field(init=False, repr=False, compare=False)
    _cross_t: Array = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        a = np.asarray(self.alpha, dtype=float)
        if a.shape != (3,) or not np.all(np.isfinite(a)) or np.linalg.norm(a) == 0:
            raise LawInputError(f"law.alpha must be a non-zero 3-vector, got {self.alpha}")
        a = a / np.linalg.norm(a)
        object.__setattr__(self, "alpha", tuple(float(v) for v in a))
        for name in ("rho", "k1", "k2"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise LawInputError(f"law.{name} must be a positive number, got {v}")
        for name in ("k0", "k3"):
            v = getattr(self, name)
            if not np.isfinite(v) or (name == "k3" and v < 0):
                raise LawInputError(f"law.{name} must be a finite number{' >= 0' if name == 'k3' else ''}, got {v}")
        if self.u_max is not None and not (np.isfinite(self.u_max) and self.u_max > 0):
            raise LawInputError(f"law.u_max must be a positive number or off, got {self.u_max}")
        object.__setattr__(self, "_axis_fallback", _orthogonal_unit(a))
        object.__setattr__(self, "_alpha", a)
        # alpha x v = Omega(alpha) v; rows of phi times Omega^T give alpha x phi_i (hot path: no np.cross).
        omega = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
        object.__setattr__(self, "_cross_t", omega.T.copy())

    @property
    def alpha_vec(self) -> Array:
        return self._alpha.copy()


def _orthogonal_unit(a: Array) -> Array:
    """A fixed unit vector orthogonal to ``a`` (the on-axis fallback bearing)."""
    seed = np.eye(3)[int(np.argmin(np.abs(a)))]
    v = seed - (seed @ a) * a
    return v / np.linalg.norm(v)


@dataclass(frozen=True)
class LawOutput:
    """Result of :func:`control_batch` for ``n`` agents and ``m`` neighbour slots.

    Attributes
    ----------
    u, u1, u2, u3, ut : (n, 3)
        Total input and its parts (eqs. 37-40); ``ut`` is the feed-forward.
    phi : (n, 3)
        Each agent's own phi^alpha, the only thing it sends to its peers.
    radial : (n,)
        ``||P_alpha p_it||``.
    plane_error : (n,)
        ``alpha^T p_it``; ``V1_i = plane_error^2 / 2``.
    V1, V2 : (n,)
        Each agent's term of eqs. (25) and (26).
    V3 : (n,)
        ``1/2 sum_j xi(||phi_i - phi_j||^2)`` over the agent's neighbours.
    gamma : (n, m)
        gamma_ij of eq. (31), zero for empty slots.
    pseudo : (n, m)
        ``||phi_i - phi_j||``, NaN-free: zero for empty slots.
    violation, saturated : (n, m) bool
        Pair inside the barrier (``<= delta``) / repulsion saturated by the guard.
    on_axis : (n,) bool
        The agent was on the target's axis and used the fallback bearing.
    limited : (n,) bool
        ``u`` was scaled down to ``u_max``.
    """

    u: Array
    u1: Array
    u2: Array
    u3: Array
    ut: Array
    phi: Array
    radial: Array
    plane_error: Array
    V1: Array
    V2: Array
    V3: Array
    gamma: Array
    pseudo: Array
    violation: NDArray[np.bool_]
    saturated: NDArray[np.bool_]
    on_axis: NDArray[np.bool_]
    limited: NDArray[np.bool_]


def bearing(p: ArrayLike, target_p: ArrayLike, params: LawParams) -> tuple[Array, Array, Array, NDArray[np.bool_]]:
    """phi^alpha of eq. (24) for positions ``p`` (n, 3).

    Returns ``(phi, radial, plane, on_axis)``: ``radial = ||P_alpha p_it||`` and
    ``plane = alpha^T p_it``.
    """
    a = params._alpha
    pit = np.atleast_2d(np.asarray(p, dtype=float)) - np.asarray(target_p, dtype=float)
    plane = pit @ a
    proj = pit - plane[:, None] * a
    radial = np.sqrt(np.einsum("ij,ij->i", proj, proj))
    on_axis = radial <= params.axis_eps
    if on_axis.any():
        phi = np.where(on_axis[:, None], params._axis_fallback, proj / np.where(on_axis, 1.0, radial)[:, None])
    else:
        phi = proj / radial[:, None]
    return phi, radial, plane, on_axis


def control_batch(
    p: Array,
    target_p: Array,
    target_v: Array,
    neighbour_phi: Array,
    neighbour_mask: NDArray[np.bool_],
    params: LawParams,
    *,
    validate: bool = True,
) -> LawOutput:
    """Evaluate the law for ``n`` agents.

    Parameters
    ----------
    p : (n, 3)
        Own positions.
    target_p, target_v : (3,)
        Target position and velocity as the agents know them.
    neighbour_phi : (n, m, 3)
        phi^alpha heard by agent i in slot k (unused slots: anything finite).
    neighbour_mask : (n, m) bool
        Which slots hold a neighbour (a_ij = 1).
    params :
        :class:`LawParams`.
    validate :
        Check shapes and finiteness (raise :class:`LawInputError`).  The
        simulator's inner loop turns it off and checks its state instead.
    """
    if validate:
        p, target_p, target_v, neighbour_phi, neighbour_mask = _validated(
            p, target_p, target_v, neighbour_phi, neighbour_mask
        )
    own = bearing(p, target_p, params)
    return _evaluate(own, target_v, neighbour_phi, neighbour_mask, params, diagnostics=True)  # type: ignore[return-value]


def control_all(
    p: Array, target_p: Array, target_v: Array, adjacency: NDArray[np.bool_], params: LawParams
) -> Array:
    """``u`` (n, 3) for agents that hear each other exactly (the ideal simulator's
    right-hand side): agent i's neighbours are the j with ``adjacency[i, j]``."""
    own = bearing(p, target_p, params)
    return _evaluate(own, target_v, own[0][None, :, :], adjacency, params, diagnostics=False)  # type: ignore[return-value]


def all_neighbours(p: Array, target_p: Array, params: LawParams) -> Array:
    """Every agent's own phi^alpha as each other agent's neighbour slots, (n, n, 3)."""
    phi = bearing(p, target_p, params)[0]
    return np.broadcast_to(phi[None, :, :], (len(phi), len(phi), 3))


def _evaluate(
    own: tuple[Array, Array, Array, NDArray[np.bool_]],
    target_v: Array,
    neighbour_phi: Array,
    mask: NDArray[np.bool_],
    params: LawParams,
    *,
    diagnostics: bool,
) -> LawOutput | Array:
    a = params._alpha
    phi, radial, plane, on_axis = own
    # alpha x phi_i^alpha: unit, orthogonal to alpha and phi (np.cross is slow on small arrays).
    tangent = phi @ params._cross_t
    diff = phi[:, None, :] - neighbour_phi  # (n, m, 3)
    x = np.einsum("ijk,ijk->ij", diff, diff)
    slope, saturated = params.barrier.slope(x)
    # Masked slots count zero (a multiply, not np.where: this is the simulator's inner loop).
    gamma = slope * np.einsum("ik,ijk->ij", tangent, diff) * mask
    gamma_sum = gamma.sum(axis=1)

    if not diagnostics and params.u_max is None:
        # The same sum as below, with the two tangential terms gathered.
        u = (
            (-params.k1 * plane)[:, None] * a
            + (-params.k2 * (radial - params.rho))[:, None] * phi
            + (params.k0 * radial - params.k3 * gamma_sum)[:, None] * tangent
            + target_v
        )
        return u

    u1 = (-params.k1 * plane)[:, None] * a
    u2 = (-params.k2 * (radial - params.rho))[:, None] * phi + (params.k0 * radial)[:, None] * tangent
    # u3 = -k3 ||P p|| grad V3 = -k3 sum_j gamma_ij (alpha x phi_i): the 1/||P p|| cancels.
    u3 = (-params.k3 * gamma_sum)[:, None] * tangent
    u = u1 + u2 + u3 + target_v

    limited = np.zeros(len(phi), dtype=bool)
    if params.u_max is not None:
        speed = np.sqrt(np.einsum("ij,ij->i", u, u))
        limited = speed > params.u_max
        if limited.any():
            u = np.where(limited[:, None], u * (params.u_max / np.where(limited, speed, 1.0))[:, None], u)
    if not diagnostics:
        return u

    return LawOutput(
        u=u,
        u1=u1,
        u2=u2,
        u3=u3,
        ut=np.array(np.broadcast_to(target_v, u.shape)),
        phi=phi,
        radial=radial,
        plane_error=plane,
        V1=0.5 * plane**2,
        V2=0.5 * (radial - params.rho) ** 2,
        V3=0.5 * np.where(mask, params.barrier.value(x), 0.0).sum(axis=1),
        gamma=gamma,
        pseudo=np.where(mask, np.sqrt(x), 0.0),
        violation=mask & (x <= params.barrier.delta**2),
        saturated=mask & saturated,
        on_axis=on_axis,
        limited=limited,
    )


def control(
    p: ArrayLike,
    target_p: ArrayLike,
    target_v: ArrayLike,
    neighbour_phis: ArrayLike,
    params: LawParams,
) -> LawOutput:
    """The law for one agent: ``neighbour_phis`` is (m, 3), one row per neighbour.

    Returns a :class:`LawOutput` with ``n = 1`` (index ``[0]`` for the agent).
    """
    nb = _numeric("neighbour_phis", neighbour_phis)
    if nb.size == 0:
        nb = np.zeros((0, 3))
    if nb.ndim != 2 or nb.shape[1] != 3:
        raise LawInputError(f"neighbour_phis must have shape (m, 3), got {nb.shape}")
    pp = _numeric("p", p)
    if pp.shape != (3,):
        raise LawInputError(f"p must be a 3-vector, got shape {pp.shape}")
    # control_batch validates (and converts) target_p and target_v itself.
    return control_batch(
        pp[None, :], cast(Array, target_p), cast(Array, target_v), nb[None], np.ones((1, len(nb)), dtype=bool), params
    )


def _numeric(name: str, value: ArrayLike) -> Array:
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise LawInputError(f"{name}: not numeric ({exc})") from None


def _validated(
    p: ArrayLike, target_p: ArrayLike, target_v: ArrayLike, neighbour_phi: ArrayLike, neighbour_mask: ArrayLike
) -> tuple[Array, Array, Array, Array, NDArray[np.bool_]]:
    arrays = {}
    for name, value, shape in (
        ("p", p, None),
        ("target_p", target_p, (3,)),
        ("target_v", target_v, (3,)),
        ("neighbour_phi", neighbour_phi, None),
    ):
        arr = _numeric(name, value)
        if shape is not None and arr.shape != shape:
            raise LawInputError(f"{name} must have shape {shape}, got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise LawInputError(f"{name} contains NaN or infinite values: {arr.tolist()}")
        arrays[name] = arr
    pp, nb = arrays["p"], arrays["neighbour_phi"]
    if pp.ndim != 2 or pp.shape[1] != 3:
        raise LawInputError(f"p must have shape (n, 3), got {pp.shape}")
    n = len(pp)
    if nb.ndim != 3 or nb.shape[0] != n or nb.shape[2] != 3:
        raise LawInputError(f"neighbour_phi must have shape ({n}, m, 3), got {nb.shape}")
    mask = np.asarray(neighbour_mask)
    if mask.shape != nb.shape[:2] or mask.dtype != bool:
        raise LawInputError(f"neighbour_mask must be a bool array of shape {nb.shape[:2]}, got {mask.dtype} {mask.shape}")
    return pp, arrays["target_p"], arrays["target_v"], nb, mask
