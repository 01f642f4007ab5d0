"""The cloth: the paper's algebraic time-delay model with link-length correction (Eq. 2-6).

Read as fixed in ``docs/model.md`` (the project's precise reading of the paper's model, with
the gaps it fills). Grid ``m x n`` (rows x cols), row ``i`` counts away from the
grasped edge, column ``j`` runs along it; arrays here are 0-based, ``c[i - 1, j - 1]``.

Delays (Eq. 2-3). Column ``j`` belongs to hand 1 when ``j <= n/2``, to hand 2 otherwise; its
lateral distance from the owning hand's column is ``delta_j = j - 1`` (hand 1) or ``n - j``
(hand 2), and

.. math:: d_{ij} = \\lambda\\, l\\, ((i - 1) + \\delta_j).

Raw positions (Eq. 3, with the lateral rest offset ``o_ij``):

.. math:: \\hat c_{ij}(t) = \\bar r_k(t - d_{ij}; j) + o_{ij} - \\kappa\\,\\tfrac12 g\\,
    e_{ij}(t)^2\\, \\hat z, \\qquad e_{ij}(t) = \\min(\\max(t, 0), d_{ij}),

where ``o_ij = [0, +-delta_j l, 0]`` and ``kappa`` (``sag``, default 0: the paper's model) is
foldopt's gravity term: a raw point the hand left ``d`` seconds ago has dropped by
``kappa g d^2 / 2``. The hand's extended trajectory ``r_bar`` is ``r_k(tau)`` for
``0 <= tau <= T`` (held at ``r_k(T)`` after the end), and before the motion it is the cloth's
initial shape: the joint climbs its own initial (hanging) column at speed ``1/lambda`` until it
reaches the grasped edge, then waits there for the lateral delay:

.. math:: \\bar r_k(\\tau; j) = r_k(0) - \\hat z\\, \\max(0, -\\tau/\\lambda - \\delta_j l),
    \\qquad \\tau < 0.

For the hand columns (``delta = 0``) this is the single history per hand; for the others it
keeps ``c(0)`` equal to the initial shape, which a single history per hand does not
(``docs/model.md``).

Link-length correction (Eq. 4-6), in the normalised form of Eq. 5-6 with a smooth guard:

.. math:: v = \\hat c - c_p, \\quad
    u = v - \\epsilon \\hat z\\, \\frac{\\epsilon^2}{\\|v\\|^2 + \\epsilon^2}, \\quad
    c = c_p + l\\, \\frac{u}{\\sqrt{\\|u\\|^2 + (10^{-4} \\epsilon)^2}},

from each hand outwards, row by row (longitudinal predecessor ``c_{i-1,j}``) and column by column
towards the centre (lateral predecessor ``c_{i,j-+1}``). A joint with both predecessors takes
``blend * longitudinal + (1 - blend) * lateral`` (a fixed weight, default 0.5). Where the raw
point coincides with its predecessor the guard points the link straight down (``-z``), the way a
cloth at rest hangs, instead of dividing by zero; the pull fades as ``eps^2 / |v|^2`` away from
that point, so it moves an ordinary link by ``eps^3 / l^2`` at most. (Any smooth guard has a
singular point somewhere, by a degree argument; this one puts it at ``v = 0.68 eps z``.)

The correction is defined once, symbolically, by :meth:`ClothModel.correction_function` (CasADi
SX); :meth:`ClothModel.correct` evaluates it over many instants either through that Function
mapped over time (``backend="casadi"``) or through a numpy wavefront over anti-diagonals of the
grid (``backend="numpy"``, the fast path). ``tests/test_cloth.py`` holds the two equal and both
to a plain loop written only in the tests.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import casadi as ca
import numpy as np

from .physics.settings import GRAVITY  # m/s^2, the physics cloth's too


@dataclass(frozen=True)
class ClothModel:
    """The algebraic cloth model of paper Eq. 2-6.

    Attributes:
        rows: m, joints away from the grasped edge (>= 2).
        cols: n, joints along the grasped edge (>= 2).
        link_m: l, link length (m).
        lam_s_per_m: lambda, normalised time delay (s/m).
        blend: Weight of the longitudinal correction for a joint with both predecessors, in
            [0, 1]; the lateral one gets ``1 - blend``.
        sag: kappa, gravity gain of the raw positions (dimensionless, 0 = the paper's model).
        eps_m: Guard of the normalisation (m); small for simulation, larger for optimisation.
        gravity: g (m/s^2).
    """

    rows: int
    cols: int
    link_m: float
    lam_s_per_m: float
    blend: float = 0.5
    sag: float = 0.0
    eps_m: float = 1e-9
    gravity: float = GRAVITY
    # built CasADi functions; not an init field, so dataclasses.replace() gives a copy with
    # other parameters a fresh cache (a shared one would hand it the old functions)
    _cache: dict = field(default_factory=dict, init=False, repr=False, compare=False, hash=False)

    # ------------------------------------------------------------------ grid bookkeeping
    @cached_property
    def owner(self) -> np.ndarray:
        """Owning hand (0 or 1) of each column, shape (n,): hand 1 where ``j <= n/2``."""
        j = np.arange(1, self.cols + 1)
        return np.where(j <= self.cols / 2, 0, 1)

    @cached_property
    def lateral_index(self) -> np.ndarray:
        """delta_j, the columns between column j and its hand's column, shape (n,)."""
        j = np.arange(1, self.cols + 1)
        return np.where(self.owner == 0, j - 1, self.cols - j)

    @cached_property
    def delays_s(self) -> np.ndarray:
        """d_ij = lambda l ((i - 1) + delta_j) (s), shape (m, n) (Eq. 2-3)."""
        i = np.arange(self.rows)[:, None]
        return self.lam_s_per_m * self.link_m * (i + self.lateral_index[None, :])

    @cached_property
    def offsets_m(self) -> np.ndarray:
        """o_ij: lateral rest offset of column j from its hand, shape (n, 3) (m)."""
        o = np.zeros((self.cols, 3))
        sign = np.where(self.owner == 0, 1.0, -1.0)
        o[:, 1] = sign * self.lateral_index * self.link_m
        return o

    @property
    def hand_columns(self) -> tuple[int, int]:
        """0-based indices of the grasped columns: (0, n - 1)."""
        return 0, self.cols - 1

    def initial_shape(self, hands0: np.ndarray) -> np.ndarray:
        """The initial cloth (m), shape (m, n, 3): hanging straight down from the hands.

        Args:
            hands0: Hand positions at t = 0, shape (2, 3) (m).
        """
        hands0 = np.asarray(hands0, float)
        base = hands0[self.owner] + self.offsets_m  # (n, 3)
        drop = np.arange(self.rows)[:, None] * self.link_m
        shape = np.repeat(base[None], self.rows, axis=0)
        shape[:, :, 2] -= drop
        return shape

    # ------------------------------------------------------------------ raw positions (Eq. 3)
    def raw_positions(self, t: np.ndarray, hand_t: np.ndarray, hand_r: np.ndarray) -> np.ndarray:
        """Raw joint positions c_hat (m) at times ``t``, shape (K, m, n, 3) (Eq. 3).

        Args:
            t: Query times (s), shape (K,).
            hand_t: Sample times of the hand trajectory (s), shape (S,), from 0, increasing.
            hand_r: Hand positions (m), shape (S, 2, 3); linear between samples, held after.
        """
        t = np.atleast_1d(np.asarray(t, float))
        # d_ij takes only m + max(delta) distinct values (multiples of lambda l): interpolate the
        # hands at those delays once, then gather per joint
        steps = np.arange(self.rows)[:, None] + self.lateral_index[None, :]  # (m, n)
        unique_delays = self.lam_s_per_m * self.link_m * np.arange(steps.max() + 1)
        tau = t[:, None] - unique_delays[None, :]  # (K, U)
        tq = np.maximum(tau, 0.0)
        at = np.empty((2, 3) + tau.shape)
        for k in (0, 1):
            for c in range(3):
                at[k, c] = np.interp(tq, hand_t, hand_r[:, k, c])
        at = at.transpose(2, 3, 0, 1)  # (K, U, 2, 3)
        out = at[:, steps, self.owner[None, :], :]  # (K, m, n, 3)
        # history before the motion: climb the hanging column, then wait for the lateral delay
        tau_ij = tau[:, steps]
        climb = np.maximum(0.0, -tau_ij / self.lam_s_per_m - (self.lateral_index * self.link_m))
        out[..., 2] -= climb
        out += self.offsets_m[None, None]
        if self.sag:
            elapsed = np.minimum(np.clip(t, 0.0, None)[:, None, None], self.delays_s[None])
            out[..., 2] -= self.sag * 0.5 * self.gravity * elapsed**2
        return out

    def raw_point(self, hand_at, t: float, i: int, j: int):
        """Raw position c_hat_ij(t) (m) of one joint (Eq. 3), for a symbolic or numeric hand.

        The same rule as :meth:`raw_positions` (delay, the history before the motion, the
        lateral offset, the sag term), written for one joint at one instant so that the
        optimiser can build it from symbolic hand positions; ``tests/test_cloth.py`` holds the
        two equal.

        Args:
            hand_at: ``hand_at(tau)`` -> position (3,) (m) of the joint's owning hand at
                ``tau >= 0``: CasADi (SX/MX/DM) or numpy.
            t: The instant (s), a number (delays and the history are decided at build time).
            i: Row, 0-based.
            j: Column, 0-based.
        """
        lam, l = self.lam_s_per_m, self.link_m
        delta = int(self.lateral_index[j])
        d = lam * l * (i + delta)
        tau = t - d
        r0 = hand_at(0.0)
        symbolic = isinstance(r0, (ca.SX, ca.MX, ca.DM))
        z = ca.DM([0.0, 0.0, 1.0]) if symbolic else np.array([0.0, 0.0, 1.0])
        offset = ca.DM(self.offsets_m[j]) if symbolic else self.offsets_m[j]
        # before the motion: climbing the joint's own hanging column, then waiting for the
        # lateral delay
        p = hand_at(tau) if tau >= 0 else r0 - z * max(0.0, -tau / lam - delta * l)
        p = p + offset
        if self.sag:
            elapsed = min(max(t, 0.0), d)
            p = p - z * (self.sag * 0.5 * self.gravity * elapsed**2)
        return p

    # ------------------------------------------------------------------ correction (Eq. 4-6)
    def _order(
        self, hand_columns_only: bool
    ) -> list[tuple[int, int, tuple[int, int] | None, tuple[int, int] | None]]:
        """Evaluation order: (i, j, longitudinal predecessor, lateral predecessor), 0-based."""
        order = []
        n = self.cols
        half1 = [j for j in range(n) if self.owner[j] == 0]
        half2 = [j for j in reversed(range(n)) if self.owner[j] == 1]
        for half in (half1, half2):
            if hand_columns_only:
                half = half[:1]
            for i in range(self.rows):
                for a, j in enumerate(half):
                    lon = (i - 1, j) if i > 0 else None
                    lat = (i, half[a - 1]) if a > 0 else None
                    order.append((i, j, lon, lat))
        return order

    def _link(self, prev, raw):
        """``prev + l * unit(raw - prev)``, guarded (Eq. 5-6, normalised form)."""
        v = raw - prev
        eps2 = self.eps_m**2
        v = v - ca.DM([0.0, 0.0, self.eps_m]) * (eps2 / (ca.sumsqr(v) + eps2))
        return prev + self.link_m * v / ca.sqrt(ca.sumsqr(v) + self._eta**2)

    @property
    def _eta(self) -> float:
        """Guard of the norm itself: 1e-4 eps, so a coinciding pair still gets l (1 - 5e-9)."""
        return 1e-4 * self.eps_m

    def _correct_sym(self, raw: ca.SX, hand_columns_only: bool) -> ca.SX:
        """Symbolic correction of ``raw`` (3, m*n), column-major joints ``i + m*j``."""
        m = self.rows
        out: dict[tuple[int, int], ca.SX] = {}
        for i, j, lon, lat in self._order(hand_columns_only):
            r = raw[:, i + m * j]
            if lon is None and lat is None:
                c = r
            elif lat is None:
                c = self._link(out[lon], r)  # type: ignore[index]  # lon is set here
            elif lon is None:
                c = self._link(out[lat], r)
            else:
                c = self.blend * self._link(out[lon], r) + (1 - self.blend) * self._link(
                    out[lat], r
                )
            out[(i, j)] = c
        if hand_columns_only:
            cols = self.hand_columns
            return ca.horzcat(*[out[(i, j)] for j in cols for i in range(m)])
        return ca.horzcat(*[out[(i, j)] for j in range(self.cols) for i in range(m)])

    def correction_function(self, hand_columns_only: bool = False) -> ca.Function:
        """The link-length correction as a CasADi Function: the model's one definition.

        Input ``raw`` (3, m*n), joints column-major (``i + m*j``, 0-based). Output ``c`` of the
        same shape, or, with ``hand_columns_only``, (3, 2m): columns 1 and n only (they depend
        on nothing else, so this is the same computation, just less of it).
        """
        key = ("correction", hand_columns_only)
        if key not in self._cache:
            raw = ca.SX.sym("raw", 3, self.rows * self.cols)
            c = self._correct_sym(raw, hand_columns_only)
            self._cache[key] = ca.Function("cloth_correction", [raw], [c], ["raw"], ["c"])
        return self._cache[key]

    def column_correction_function(self) -> ca.Function:
        """The correction of one hand column alone: ``raw`` (3, m) -> ``c`` (3, m).

        A hand column depends on nothing but its own raw points (it has no lateral
        predecessor), so this is :meth:`correction_function`'s hand column, built from the
        same link rule; the optimiser uses it for the side-view profile.
        """
        key = ("column",)
        if key not in self._cache:
            raw = ca.SX.sym("raw", 3, self.rows)
            cols = [raw[:, 0]]
            for i in range(1, self.rows):
                cols.append(self._link(cols[-1], raw[:, i]))
            self._cache[key] = ca.Function(
                "column_correction", [raw], [ca.horzcat(*cols)], ["raw"], ["c"]
            )
        return self._cache[key]

    def correct(self, raw: np.ndarray, backend: str = "numpy") -> np.ndarray:
        """Corrected joint positions (m) from raw ones, shape (K, m, n, 3) -> (K, m, n, 3).

        Args:
            raw: Raw positions from :meth:`raw_positions`.
            backend: ``"numpy"`` (fast wavefront) or ``"casadi"`` (the symbolic Function,
                mapped over the K instants).
        """
        raw = np.asarray(raw, float)
        if backend == "casadi":
            return self._correct_casadi(raw)
        if backend == "numpy":
            return self._correct_numpy(raw)
        raise ValueError(f"unknown backend {backend!r}: 'numpy' or 'casadi'")

    def _correct_casadi(self, raw: np.ndarray) -> np.ndarray:
        K = raw.shape[0]
        key = ("map", K)
        if key not in self._cache:
            self._cache[key] = self.correction_function().map(K, "serial")
        m, n = self.rows, self.cols
        flat = raw.transpose(3, 0, 2, 1).reshape(3, K * n * m)  # (3, K*(j*m+i))
        out = np.asarray(self._cache[key](flat))
        return out.reshape(3, K, n, m).transpose(1, 3, 2, 0)

    @cached_property
    def _wavefront(self):
        """Index plan of the numpy fast path: anti-diagonals of each half's local grid."""
        n, m = self.cols, self.rows
        half1 = [j for j in range(n) if self.owner[j] == 0]
        half2 = [j for j in reversed(range(n)) if self.owner[j] == 1]
        width = max(len(half1), len(half2))
        # local column a of half h -> global column; hand 1's half is padded (odd n) with a copy
        # of its outermost column, computed and then discarded
        local = np.array([(half + [half[-1]] * width)[:width] for half in (half1, half2)])
        diagonals = []
        for s in range(m + width - 1):
            i = np.arange(max(0, s - width + 1), min(m, s + 1))
            a = s - i
            w_lon = np.where(a == 0, 1.0, np.where(i == 0, 0.0, self.blend))
            diagonals.append((i, a, w_lon))
        return local, width, diagonals

    def _correct_numpy(self, raw: np.ndarray) -> np.ndarray:
        local, width, diagonals = self._wavefront
        l, eps, eta = self.link_m, self.eps_m, self._eta
        eps2, eta2 = eps * eps, eta * eta
        # R[xyz, h, i, a, K]: raw positions on each half's local grid, coordinates first and
        # time last, so that every operation runs over contiguous time samples
        R = np.ascontiguousarray(raw[:, :, local, :].transpose(4, 2, 1, 3, 0))
        C = np.zeros_like(R)  # zeros, not empty: masked-out predecessors are read (weight 0)

        def link(prev, r):
            v = r - prev
            n2 = (v * v).sum(axis=0)
            v[2] -= eps * eps2 / (n2 + eps2)
            scale = l / np.sqrt((v * v).sum(axis=0) + eta2)
            v *= scale
            v += prev
            return v

        for i, a, w_lon in diagonals:
            r = R[:, :, i, a]  # (3, 2, D, K)
            if i.size == 1 and i[0] == 0 and a[0] == 0:
                C[:, :, 0, 0] = r[:, :, 0]
                continue
            lon = link(C[:, :, np.maximum(i - 1, 0), a], r)
            if np.all(w_lon == 1.0):
                C[:, :, i, a] = lon
                continue
            lat = link(C[:, :, i, np.maximum(a - 1, 0)], r)
            w = w_lon[:, None]
            c = lat + w * (lon - lat)
            root = (i == 0) & (a == 0)
            if root.any():
                c[:, :, root] = r[:, :, root]
            C[:, :, i, a] = c
        out = np.empty_like(raw)
        for h in (0, 1):
            cols = local[h]
            distinct = len(dict.fromkeys(cols.tolist()))
            out[:, :, cols[:distinct], :] = C[:, h, :, :distinct].transpose(3, 1, 2, 0)
        return out

    # ------------------------------------------------------------------ the whole model
    def evaluate(
        self, t: np.ndarray, hand_t: np.ndarray, hand_r: np.ndarray, backend: str = "numpy"
    ) -> np.ndarray:
        """The cloth c(t) (m), shape (K, m, n, 3), for a sampled hand trajectory (Eq. 2-6)."""
        return self.correct(self.raw_positions(t, hand_t, hand_r), backend=backend)

    def link_lengths(self, cloth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Longitudinal (..., m-1, n) and lateral (..., m, n-1) link lengths (m) of a cloth."""
        lon = np.linalg.norm(np.diff(cloth, axis=-3), axis=-1)
        lat = np.linalg.norm(np.diff(cloth, axis=-2), axis=-1)
        return lon, lat
