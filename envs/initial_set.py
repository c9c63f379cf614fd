"""The support of an env's initial-state distribution, as a set the certificates of whole initial sets split.

An :class:`InitialSet` describes the first observations ``reset()`` can return through a low-dimensional
*start parameter* ``u`` (for the Ball envs, the start position ``xy``) drawn from a distribution on a box
``[lo, hi]``.  It answers three questions of any sub-box ``[u_lo, u_hi]`` of that box:

* :meth:`InitialSet.observation_box`: an ℓ∞ box of observations that contains every first observation a start
  in the sub-box can give (a sound outer box: the certificates bound the loop from every state in it);
* :meth:`InitialSet.mass`: the probability the reset distribution puts on the sub-box (so that the share of the
  distribution a certificate covers is a sum over sub-boxes);
* :meth:`InitialSet.contains`: whether observations lie in the box of the whole set (what a test checks of the
  real resets).

:class:`BallStartSet` is the Ball envs' set: the ball at rest at ``xy`` uniform on a rectangle, or on an annulus
drawn from a square by rejection (Ball-Circle), observed after one force-free physics step.  The Ant envs'
reset noise enters their observation through the body's orientation and joint angles; no set is given for them.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Protocol, runtime_checkable

import numpy as np
from scipy import integrate

__all__ = ["InitialSet", "BallStartSet", "disk_rectangle_area", "initial_set_of"]


@runtime_checkable
class InitialSet(Protocol):
    """The support of an initial-state distribution through a start parameter (module docstring).

    Attributes:
        names: the start parameter's coordinates, e.g. ``("x", "y")``.
        lo: the parameter box's lower corner ``(k,)``; hi: its upper corner.
        obs_dim: the observation dimension n.
    """

    names: tuple[str, ...]

    @property
    def lo(self) -> np.ndarray: ...

    @property
    def hi(self) -> np.ndarray: ...

    @property
    def obs_dim(self) -> int: ...

    def observation_box(self, u_lo: np.ndarray, u_hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(obs_lo, obs_hi)``, each ``(K, n)``: a box containing every first observation from each of the ``K``
        sub-boxes ``[u_lo[i], u_hi[i]]`` (``(K, k)`` each)."""
        ...

    def mass(self, u_lo: np.ndarray, u_hi: np.ndarray) -> np.ndarray:
        """The reset distribution's probability of each sub-box, ``(K,)``; 1 for the whole box."""
        ...

    def contains(self, obs: np.ndarray) -> np.ndarray:
        """Whether each observation ``(M, n)`` lies in the observation box of the whole set, ``(M,)``."""
        ...

    def project(self, u: np.ndarray) -> np.ndarray:
        """A start parameter of the support near each ``u`` ``(M, k)``: ``u`` itself where it is in the support."""
        ...


def disk_rectangle_area(r: float, x0: float, x1: float, y0: float, y1: float) -> float:
    """The area of the rectangle ``[x0, x1] × [y0, y1]`` inside the disk ‖xy‖ ≤ r (centered at the origin).

    ∫_{x0}^{x1} |[y0, y1] ∩ [−h(x), h(x)]| dx with h(x) = √(r² − x²), by adaptive quadrature with the kinks of
    the integrand (where h crosses y0 or y1, and x = ±r) as break points; accurate to about 1e-12 relative.
    """
    if r <= 0 or x1 <= x0 or y1 <= y0:
        return 0.0
    a, b = max(x0, -r), min(x1, r)
    if b <= a:
        return 0.0

    def width(x: float) -> float:
        h = math.sqrt(max(r * r - x * x, 0.0))
        return max(0.0, min(y1, h) - max(y0, -h))

    kinks = sorted({x for y in (y0, y1) if abs(y) < r for x in (math.sqrt(r * r - y * y), -math.sqrt(r * r - y * y))
                    if a < x < b})
    edges = [a, *kinks, b]
    return float(sum(integrate.quad(width, lo, hi, epsabs=0.0, epsrel=1e-12, limit=200)[0]
                     for lo, hi in zip(edges[:-1], edges[1:])))


@dataclasses.dataclass(frozen=True)
class BallStartSet:
    """The Ball envs' initial set: the ball at rest at ``xy`` uniform on ``[xy_lo, xy_hi]`` ∩ {r_lo ≤ ‖xy‖ ≤ r_hi}.

    The first observation is ``[p·x, p·y, v·v_x, v·v_y, w·ω, ring]`` after one force-free physics step from rest
    on the ground: the position as placed, the velocities zero up to the physics' round-off (measured ≤ 3e-15 in
    observation units over 300 resets; ``rest_slack`` bounds them), and for Ball-Circle the distance to the ring
    ``(‖xy‖ − ring_radius) / ring_scale``.  The observation is float32: every coordinate's box is widened by its
    float32 rounding.

    Attributes:
        xy_lo: the lower corner of the start rectangle (m); xy_hi: its upper corner.
        r_lo: the least distance of a start from the origin (m; 0: none); r_hi: the largest (``inf``: none).
        pos_scale: p; vel_scale: v; ang_scale: w (the env's observation scales).
        ring_radius: the ring whose distance is the last coordinate (``None``: no such coordinate).
        ring_scale: the scale of that distance.
        rest_slack: the half-width of the velocity coordinates' box, in observation units.
        names: the start parameter's coordinates.
    """

    xy_lo: tuple[float, float]
    xy_hi: tuple[float, float]
    r_lo: float = 0.0
    r_hi: float = math.inf
    pos_scale: float = 0.1
    vel_scale: float = 0.2
    ang_scale: float = 0.1
    ring_radius: float | None = None
    ring_scale: float = 10.0
    rest_slack: float = 1e-9
    names: tuple[str, ...] = ("x", "y")

    def __post_init__(self) -> None:
        if not all(math.isfinite(v) for v in (*self.xy_lo, *self.xy_hi)) or \
                not all(lo <= hi for lo, hi in zip(self.xy_lo, self.xy_hi)):
            raise ValueError(f"the start rectangle must be finite with xy_lo <= xy_hi, got {self.xy_lo}, {self.xy_hi}")
        if not (0.0 <= self.r_lo <= self.r_hi):
            raise ValueError(f"the start annulus needs 0 <= r_lo <= r_hi, got {self.r_lo}, {self.r_hi}")
        if self.rest_slack < 0:
            raise ValueError(f"rest_slack must be >= 0, got {self.rest_slack}")

    @property
    def lo(self) -> np.ndarray:
        """The start rectangle's lower corner."""
        return np.asarray(self.xy_lo, dtype=np.float64)

    @property
    def hi(self) -> np.ndarray:
        """The start rectangle's upper corner."""
        return np.asarray(self.xy_hi, dtype=np.float64)

    @property
    def obs_dim(self) -> int:
        """7, or 8 with the ring's distance."""
        return 7 + (self.ring_radius is not None)

    def _norm_range(self, u_lo: np.ndarray, u_hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The least and largest ‖xy‖ over each rectangle, clipped to the annulus."""
        nearest = np.clip(0.0, u_lo, u_hi)                        # the rectangle's point closest to the origin
        farthest = np.maximum(np.abs(u_lo), np.abs(u_hi))
        return (np.maximum(np.linalg.norm(nearest, axis=-1), self.r_lo),
                np.minimum(np.linalg.norm(farthest, axis=-1), self.r_hi))

    def observation_box(self, u_lo: np.ndarray, u_hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The box of first observations from each sub-rectangle (see the class docstring)."""
        u_lo, u_hi = np.atleast_2d(np.asarray(u_lo, np.float64)), np.atleast_2d(np.asarray(u_hi, np.float64))
        K = u_lo.shape[0]
        lo = np.full((K, self.obs_dim), -self.rest_slack)
        hi = np.full((K, self.obs_dim), self.rest_slack)
        lo[:, :2], hi[:, :2] = self.pos_scale * u_lo, self.pos_scale * u_hi
        if self.ring_radius is not None:
            r_min, r_max = self._norm_range(u_lo, u_hi)
            lo[:, 7] = (r_min - self.ring_radius) / self.ring_scale
            hi[:, 7] = (np.maximum(r_max, r_min) - self.ring_radius) / self.ring_scale
        rounding = np.maximum(np.abs(lo), np.abs(hi)) * float(np.finfo(np.float32).eps)  # float32 observations
        return lo - rounding, hi + rounding

    def _area(self, x0: float, x1: float, y0: float, y1: float) -> float:
        if math.isinf(self.r_hi):
            outer = max(0.0, x1 - x0) * max(0.0, y1 - y0)
        else:
            outer = disk_rectangle_area(self.r_hi, x0, x1, y0, y1)
        return outer - (disk_rectangle_area(self.r_lo, x0, x1, y0, y1) if self.r_lo > 0 else 0.0)

    def mass(self, u_lo: np.ndarray, u_hi: np.ndarray) -> np.ndarray:
        """The uniform start distribution's probability of each sub-rectangle: its area inside the annulus (and
        the start rectangle) over the whole set's area."""
        u_lo, u_hi = np.atleast_2d(np.asarray(u_lo, np.float64)), np.atleast_2d(np.asarray(u_hi, np.float64))
        a_lo, a_hi = np.maximum(u_lo, self.lo), np.minimum(u_hi, self.hi)
        total = self._area(*self.lo[:1], *self.hi[:1], *self.lo[1:], *self.hi[1:])
        if total <= 0:
            return np.where(np.all(a_lo <= a_hi, axis=1), 1.0, 0.0)  # a point start: all mass on the boxes holding it
        return np.array([self._area(a[0], b[0], a[1], b[1]) / total for a, b in zip(a_lo, a_hi)])

    def project(self, u: np.ndarray) -> np.ndarray:
        """Each ``u`` clipped to the rectangle, then moved along its ray into the annulus (``(r_lo, 0)`` from the
        origin)."""
        u = np.clip(np.atleast_2d(np.asarray(u, dtype=np.float64)), self.lo, self.hi)
        r = np.linalg.norm(u, axis=1, keepdims=True)
        ray = np.where(r > 0, u / np.where(r > 0, r, 1.0), np.array([[1.0, 0.0]]))
        return np.clip(ray * np.clip(r, self.r_lo, self.r_hi), self.lo, self.hi)

    def contains(self, obs: np.ndarray) -> np.ndarray:
        """Whether each observation lies in the observation box of the whole set."""
        lo, hi = self.observation_box(self.lo, self.hi)
        obs = np.atleast_2d(np.asarray(obs, dtype=np.float64))
        return np.all((obs >= lo) & (obs <= hi), axis=1)


def initial_set_of(env: object) -> InitialSet | None:
    """The :class:`InitialSet` an env instance offers through an ``initial_set()`` method (wrappers looked
    through), or ``None`` where it has none."""
    method = getattr(getattr(env, "unwrapped", env), "initial_set", None)
    if method is None:
        return None
    start = method()
    if not isinstance(start, InitialSet):
        raise TypeError(f"{type(env).__name__}.initial_set() returned {type(start).__name__}; it must return an "
                        "envs.initial_set.InitialSet (names, lo, hi, obs_dim, observation_box, mass, contains)")
    return start
