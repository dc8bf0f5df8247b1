"""Cable geometry of the control point C (Sec. VII-D/E, outlook VII-F2b): N cables meet at C.

The formation is a cone of N cables around an axis b (unit, from C toward the robots): cable k
points along u_k = cos(a) b + sin(a) (cos(phi_k) l' + sin(phi_k) f') with a the half-aperture
(the `angle` between the two cables of the V is 2a; for three cables it is the aperture of the
tetrahedron's cone) and phi_k = pi/2 + 2 pi k / N, so robot 0 is on the left and, for the V,
robot 1 on the right: the V spreads across the walking direction, as in Fig. 12. The axis b is
tilted by `tilt` from the vertical toward the forward (lean) direction f.

Statics at C (point-mass model). The DAE gives one force F at C that moves the object as
commanded; any F + s g_hat with g_hat the unit vector from G to C moves it the same way (a force
along the rigid segment GC passes straight to the ground at G). So the robots must deliver

    sum_k T_k u_k = F + s g_hat,      t_min_k <= T_k <= t_max_k,

with s free (the ground share). We pick s and T with the least total tension (an LP; the
closed-form 3x3 solve for the V). For a fixed net force that is the least internal force, which
we report as  internal = sum_k T_k - |sum_k T_k u_k|  (tension spent pulling the cables against
each other; zero only when all cables are parallel). The formation's tilt is chosen once by
minimising the same total tension at a reference force (`best_tilt`).

The inverse (`locate_c`): a cable is a distance limit |C - p_k| <= l_k, so C is the point of the
intersection of the balls nearest to where the object puts it (a hint), found in closed form for
up to three cables; a cable is taut where its limit is active and slack when the distance is
shorter than its length.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

EZ = np.array([0.0, 0.0, 1.0])
# default smallest elevation of a cable above the horizontal (robots stay above C); quadrotors
# use more (planner.allocation), an arm may hold its cable level with C
MIN_ELEVATION = math.radians(0.0)


class CableError(ValueError):
    """A cable problem with no solution; the message says which input to change."""


@dataclass
class CableSolution:
    """Tensions (N), the ground share s (N, along g_hat), the robots' net force, residual."""

    tensions: np.ndarray
    ground_share: float
    net_force: np.ndarray
    residual: float
    internal_force: float
    feasible: bool
    reason: str = ""


def formation_frame(heading: float) -> np.ndarray:
    """Columns f (forward = the lean direction x_g), l (left), z (up) for a heading angle (rad,
    from the world x axis to f)."""
    c, s = math.cos(heading), math.sin(heading)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def cable_directions(n: int, angle: float, tilt: float, heading: float = 0.0) -> np.ndarray:
    """(n, 3) unit vectors from C toward each robot in the world frame (module docstring)."""
    if n < 1:
        raise CableError(f"a cable formation needs at least one cable, got N = {n}")
    if n >= 2 and not 0.0 < angle < math.pi:
        raise CableError(
            f"angle between cables must be in (0, 180) deg, got {math.degrees(angle):.1f}"
        )
    a = 0.0 if n == 1 else 0.5 * angle
    ct, st = math.cos(tilt), math.sin(tilt)
    b = np.array([st, 0.0, ct])          # axis, in the formation frame (f, l, z)
    e1 = np.array([0.0, 1.0, 0.0])       # left
    e2 = np.array([ct, 0.0, -st])        # completes (e1, e2) perpendicular to b
    u = np.empty((n, 3))
    for k in range(n):
        ph = math.pi / 2 + 2 * math.pi * k / n
        u[k] = math.cos(a) * b + math.sin(a) * (math.sin(ph) * e1 + math.cos(ph) * e2)
    return u @ formation_frame(heading).T


def pair_angle(n: int, angle: float) -> float:
    """Angle between neighbouring cables for a cone of n cables with aperture `angle`."""
    if n < 2:
        return 0.0
    a = 0.5 * angle
    return math.acos(max(-1.0, min(1.0, math.cos(a) ** 2
                                   + math.sin(a) ** 2 * math.cos(2 * math.pi / n))))


def internal_force(tensions: np.ndarray, directions: np.ndarray) -> float:
    """sum T_k - |sum T_k u_k|: tension that cancels inside the formation (N)."""
    t = np.asarray(tensions, float)
    return float(t.sum() - np.linalg.norm(t @ directions))


def solve_tensions(directions: np.ndarray, force: np.ndarray, g_hat: np.ndarray | None,
                   t_min: np.ndarray | float, t_max: np.ndarray | float,
                   max_lift: float = math.inf) -> CableSolution:
    """Tensions that deliver `force` at C up to the ground share along g_hat (None: no ground
    share, the force must be met exactly), with the least total tension; `max_lift` caps the
    robots' net vertical force (they never carry more than the weight).

    The result is always finite. When no tension set inside the bounds exists, `feasible` is
    False, `reason` says why, and the tensions are the bounded least-squares compromise."""
    U = np.asarray(directions, float)
    n = U.shape[0]
    if n < 1:
        raise CableError("no cables: N = 0 robots cannot hold C")
    F = np.asarray(force, float).reshape(3)
    if not np.all(np.isfinite(F)):
        raise CableError(f"force at C must be finite, got {F.tolist()}")
    lo = np.broadcast_to(np.asarray(t_min, float), (n,)).copy()
    hi = np.broadcast_to(np.asarray(t_max, float), (n,)).copy()
    if np.any(lo < 0) or np.any(hi <= lo):
        raise CableError(f"tension bounds need 0 <= t_min < t_max, got {lo.tolist()}, "
                         f"{hi.tolist()}")
    # K x = F with x = (T_1..T_n, s)
    cols = [U.T]
    if g_hat is not None:
        cols.append(-np.asarray(g_hat, float).reshape(3, 1))
    K = np.hstack(cols)
    m = K.shape[1]
    x = None
    if m == 3 and abs(np.linalg.det(K)) > 1e-9:
        x = np.linalg.solve(K, F)
        t = x[:n]
        lift = float((t @ U)[2])
        ok = bool(np.all(t >= lo - 1e-9) and np.all(t <= hi + 1e-9) and lift <= max_lift + 1e-9)
        if ok:
            return _solution(U, g_hat, F, x, n, True)
    elif m < 3:
        from scipy.optimize import lsq_linear

        lb = np.concatenate([lo, np.full(m - n, -np.inf)])
        ub = np.concatenate([hi, np.full(m - n, np.inf)])
        r = lsq_linear(K, F, bounds=(lb, ub))
        sol = _solution(U, g_hat, F, r.x, n, True)
        if sol.residual <= 1e-9 * (1.0 + float(np.linalg.norm(F))) \
                and float(sol.net_force[2]) <= max_lift + 1e-9:
            return sol
    elif m > 3:
        from scipy.optimize import linprog

        c = np.concatenate([np.ones(n), np.zeros(m - n)])
        bounds = [(lo[k], hi[k]) for k in range(n)] + [(None, None)] * (m - n)
        a_ub = None
        b_ub = None
        if math.isfinite(max_lift):
            a_ub = np.concatenate([U[:, 2], np.zeros(m - n)])[None, :]
            b_ub = np.array([max_lift])
        res = linprog(c, A_ub=a_ub, b_ub=b_ub, A_eq=K, b_eq=F, bounds=bounds, method="highs")
        if res.status == 0:
            return _solution(U, g_hat, F, res.x, n, True)
    # infeasible: bounded least squares, and say why
    from scipy.optimize import lsq_linear

    lb = np.concatenate([lo, np.full(m - n, -np.inf)])
    ub = np.concatenate([hi, np.full(m - n, np.inf)])
    r = lsq_linear(K, F, bounds=(lb, ub))
    sol = _solution(U, g_hat, F, r.x, n, False)
    sol.reason = _why(U, g_hat, F, x, n, lo, hi, max_lift)
    return sol


def _solution(U: np.ndarray, g_hat: np.ndarray | None, F: np.ndarray, x: np.ndarray, n: int,
              feasible: bool) -> CableSolution:
    t = np.asarray(x[:n], float).copy()
    s = float(x[n]) if g_hat is not None else 0.0
    net = t @ U
    target = F + (s * np.asarray(g_hat, float) if g_hat is not None else 0.0)
    return CableSolution(tensions=t, ground_share=s, net_force=net,
                         residual=float(np.linalg.norm(net - target)),
                         internal_force=internal_force(t, U), feasible=feasible)


def _why(U, g_hat, F, x, n, lo, hi, max_lift) -> str:
    if x is not None:
        t = x[:n]
        k = int(np.argmin(t - lo))
        if t[k] < lo[k]:
            return (f"cable {k} would need tension {t[k]:.3g} N < t_min {lo[k]:.3g} N: the force "
                    f"at C ({np.round(F, 3).tolist()} N) is outside the cone of the cables "
                    "(change the angle or tilt of the formation, or the nutation)")
        k = int(np.argmax(t - hi))
        if t[k] > hi[k]:
            return (f"cable {k} would need tension {t[k]:.3g} N > t_max {hi[k]:.3g} N "
                    "(open the formation less, or use stronger robots)")
        return (f"the robots would lift {float((t @ U)[2]):.3g} N, more than the object's "
                f"weight {max_lift:.3g} N")
    if n == 1 or (g_hat is None and n < 3) or (n == 2 and g_hat is not None):
        return (f"the force at C ({np.round(F, 3).tolist()} N) is not in the span of the "
                f"{n} cable(s) (and of the ground share along GC)")
    return (f"no tensions in [{lo.min():.3g}, {hi.max():.3g}] N deliver the force at C "
            f"({np.round(F, 3).tolist()} N): it is outside the cone of the cables")


def single_cable_direction(force: np.ndarray, g_hat: np.ndarray,
                           min_elevation: float = MIN_ELEVATION) -> np.ndarray:
    """Direction of one cable (from C to the robot): along F + s g_hat with s giving the least
    tension, kept at least MIN_ELEVATION above the horizontal."""
    F = np.asarray(force, float)
    g = np.asarray(g_hat, float)
    s = -float(F @ g)
    best = None
    for ss in (s, *np.linspace(-5 * np.linalg.norm(F) - 1, 5 * np.linalg.norm(F) + 1, 401)):
        v = F + ss * g
        nv = np.linalg.norm(v)
        if nv < 1e-12 or v[2] / nv < math.sin(min_elevation) + 1e-9:
            continue
        if best is None or nv < best[0]:
            best = (nv, v / nv)
    if best is None:
        raise CableError(
            f"one cable cannot deliver the force at C ({np.round(F, 3).tolist()} N): it would "
            f"rise less than {math.degrees(min_elevation):.0f} deg; use two or more cables or "
            "caging"
        )
    return best[1]


def best_tilt(n: int, angle: float, heading: float, force: np.ndarray, g_hat: np.ndarray,
              t_min: np.ndarray | float, t_max: np.ndarray | float,
              max_lift: float = math.inf, min_elevation: float = MIN_ELEVATION) -> float:
    """Tilt of the formation axis (rad, toward forward) with the least total tension for the
    reference force, every cable at least min_elevation above the horizontal."""
    a = 0.5 * angle if n >= 2 else 0.0
    # lowest cable elevation: cos(a) cos(tilt) - sin(a) sin|tilt| cos(...) ~ bound the tilt
    lim = max(0.0, math.pi / 2 - a - min_elevation) if n >= 3 else None
    if n == 2:
        c = math.sin(min_elevation) / max(math.cos(a), 1e-12)
        if c >= 1.0:
            raise CableError(
                f"the V with {math.degrees(angle):.1f} deg between its cables is too flat: "
                f"the cables must rise at least {math.degrees(min_elevation):.0f} deg above "
                "the horizontal"
            )
        lim = math.acos(c)
    if lim is not None:
        lim = min(lim, math.radians(80.0))
    if lim is None or lim <= 0.0:
        raise CableError(
            f"the formation's aperture {math.degrees(angle):.1f} deg is too wide for "
            f"{n} cables (each must rise {math.degrees(min_elevation):.0f} deg above horizontal)"
        )
    grid = np.linspace(-lim, lim, 121)
    best: tuple[float, float] | None = None
    worst_reason = ""
    strong: float | None = None
    for tl in grid:
        U = cable_directions(n, angle, float(tl), heading)
        if np.min(U[:, 2]) < math.sin(min_elevation) - 1e-9:
            continue
        sol = solve_tensions(U, force, g_hat, t_min, t_max, max_lift)
        if not sol.feasible:
            worst_reason = sol.reason
            free = solve_tensions(U, force, g_hat, t_min, math.inf, max_lift)
            if free.feasible:
                need = float(free.tensions.max())
                strong = need if strong is None else min(strong, need)
            continue
        total = float(sol.tensions.sum())
        if best is None or total < best[0] - 1e-12:
            best = (total, float(tl))
    if best is None:
        if strong is not None:
            raise CableError(
                f"no tilt of the formation holds C within the robots' tension limits: a cable "
                f"would carry at least {strong:.3g} N, above t_max "
                f"{float(np.min(np.asarray(t_max, float))):.3g} N (use stronger robots)")
        raise CableError(f"no tilt of the formation holds C: {worst_reason}")
    # refine around the best grid point
    from scipy.optimize import minimize_scalar

    step = grid[1] - grid[0]

    def cost(tl: float) -> float:
        U = cable_directions(n, angle, tl, heading)
        if np.min(U[:, 2]) < math.sin(min_elevation) - 1e-9:
            return 1e12
        sol = solve_tensions(U, force, g_hat, t_min, t_max, max_lift)
        return float(sol.tensions.sum()) if sol.feasible else 1e12

    r = minimize_scalar(cost, bounds=(max(-lim, best[1] - step), min(lim, best[1] + step)),
                        method="bounded", options={"xatol": 1e-6})
    return float(r.x) if r.fun <= best[0] else best[1]


# ---------------------------------------------------------------------------------------------
# inverse: where C is, which cables are taut


def _nearest_on_sphere(x: np.ndarray, p: np.ndarray, r: float) -> np.ndarray:
    d = x - p
    nd = np.linalg.norm(d)
    if nd < 1e-12:
        d, nd = -EZ, 1.0
    return p + r * d / nd


def _nearest_on_circle(x: np.ndarray, p1: np.ndarray, r1: float, p2: np.ndarray, r2: float
                       ) -> np.ndarray | None:
    dv = p2 - p1
    d = float(np.linalg.norm(dv))
    if d < 1e-12 or d > r1 + r2 or d < abs(r1 - r2):
        return None
    n = dv / d
    a = (d * d + r1 * r1 - r2 * r2) / (2 * d)
    rho = math.sqrt(max(r1 * r1 - a * a, 0.0))
    m = p1 + a * n
    w = x - m
    w = w - (w @ n) * n
    nw = np.linalg.norm(w)
    if nw < 1e-12:
        w = np.cross(n, EZ)
        if np.linalg.norm(w) < 1e-9:
            w = np.cross(n, np.array([1.0, 0.0, 0.0]))
        w = np.cross(w, n)
        nw = np.linalg.norm(w)
        w = -w if w[2] > 0 else w   # prefer below the robots
    return m + rho * w / nw


def _sphere_triple(p: list[np.ndarray], r: list[float]) -> list[np.ndarray]:
    """The (up to two) points at distances r from the three centres p (trilateration)."""
    ex = p[1] - p[0]
    d = np.linalg.norm(ex)
    if d < 1e-12:
        return []
    ex = ex / d
    i = ex @ (p[2] - p[0])
    ey = p[2] - p[0] - i * ex
    ny = np.linalg.norm(ey)
    if ny < 1e-12:
        return []
    ey = ey / ny
    ez = np.cross(ex, ey)
    j = ey @ (p[2] - p[0])
    x = (r[0] ** 2 - r[1] ** 2 + d * d) / (2 * d)
    y = (r[0] ** 2 - r[2] ** 2 + i * i + j * j) / (2 * j) - i * x / j
    z2 = r[0] ** 2 - x * x - y * y
    if z2 < 0:
        return []
    z = math.sqrt(z2)
    base = p[0] + x * ex + y * ey
    return [base + z * ez, base - z * ez]


def locate_c_taut(anchors: np.ndarray, lengths: np.ndarray, hint: np.ndarray,
                  contact: np.ndarray | None = None) -> tuple[np.ndarray, list[bool]]:
    """C with every cable taut (rigid rods: the object's weight keeps them so, as the
    closed-loop simulation assumes): the point nearest to `hint` at distance l_k from every
    anchor p_k (one cable: its sphere; two: the circle of the V; three: the tetrahedron's
    apex). More than three cables, or no such point: locate_c's slack-capable answer.

    contact: the contact point G of a rolling object whose C is `hint`. The rim point at G is
    at rest while it rolls, so C moves on the sphere about G through the hint; with one or two
    cables C is then the point on the rods *and* that sphere (a world that prescribes C's
    horizontal position while the object sets its height keeps the object's C on the rods),
    the one nearest to the hint. Where they do not meet the object cannot be on every rod at
    once: the cables are not all taut, and C is where the slack-capable model puts it
    (locate_c: the hint itself when it is within every cable's reach), never a point of the
    rods the object cannot reach."""
    P = np.asarray(anchors, float).reshape(-1, 3)
    L = np.asarray(lengths, float).reshape(-1)
    h = np.asarray(hint, float).reshape(3)
    n = P.shape[0]
    ok = (n == L.shape[0] and bool(np.all(np.isfinite(P))) and bool(np.all(np.isfinite(h)))
          and bool(np.all(L > 0)))
    if ok:
        cands: list[np.ndarray] = []
        if contact is not None and n in (1, 2) and bool(np.all(np.isfinite(contact))):
            g = np.asarray(contact, float).reshape(3)
            rho = float(np.linalg.norm(h - g))
            if n == 1:
                c = _nearest_on_circle(h, P[0], float(L[0]), g, rho)
                cands = [] if c is None else [c]
            else:
                cands = _sphere_triple([P[0], P[1], g], [float(L[0]), float(L[1]), rho])
            if not cands:
                return locate_c(P, L, h)
        if not cands and n == 1:
            cands = [_nearest_on_sphere(h, P[0], float(L[0]))]
        elif not cands and n == 2:
            c = _nearest_on_circle(h, P[0], float(L[0]), P[1], float(L[1]))
            cands = [] if c is None else [c]
        elif not cands and n == 3:
            cands = _sphere_triple([P[0], P[1], P[2]], [float(x) for x in L])
        if cands:
            return min(cands, key=lambda c: float(np.linalg.norm(c - h))), [True] * n
    return locate_c(P, L, h)


def locate_c(anchors: np.ndarray, lengths: np.ndarray, hint: np.ndarray,
             tol: float = 1e-6) -> tuple[np.ndarray, list[bool]]:
    """C as the point of {x : |x - p_k| <= l_k for all k} nearest to `hint` (where the object
    would put C), and per cable whether it is taut (its limit active, within tol)."""
    P = np.asarray(anchors, float).reshape(-1, 3)
    L = np.asarray(lengths, float).reshape(-1)
    h = np.asarray(hint, float).reshape(3)
    n = P.shape[0]
    if n < 1:
        raise CableError("no cables: N = 0 robots cannot locate C")
    if P.shape[0] != L.shape[0]:
        raise CableError(f"{P.shape[0]} robot positions but {L.shape[0]} cable lengths")
    if np.any(L <= 0) or not np.all(np.isfinite(L)):
        raise CableError(f"cable lengths must be finite and > 0, got {L.tolist()}")
    if not (np.all(np.isfinite(P)) and np.all(np.isfinite(h))):
        raise CableError("robot positions and the C hint must be finite")
    for i, j in itertools.combinations(range(n), 2):
        d = float(np.linalg.norm(P[i] - P[j]))
        if d > L[i] + L[j]:
            raise CableError(
                f"cables too short to reach: robots {i} and {j} are {d:.3f} m apart but their "
                f"cables reach only {L[i]:.3f} + {L[j]:.3f} = {L[i] + L[j]:.3f} m"
            )

    def inside(x: np.ndarray) -> bool:
        return bool(np.all(np.linalg.norm(P - x, axis=1) <= L + tol))

    cands: list[np.ndarray] = []
    if inside(h):
        cands.append(h)
    else:
        for k in range(n):
            cands.append(_nearest_on_sphere(h, P[k], L[k]))
        for i, j in itertools.combinations(range(n), 2):
            c = _nearest_on_circle(h, P[i], L[i], P[j], L[j])
            if c is not None:
                cands.append(c)
        for tri in itertools.combinations(range(n), 3):
            cands += _sphere_triple([P[k] for k in tri], [L[k] for k in tri])
    feas = [c for c in cands if inside(c)]
    if not feas and n > 3:
        feas = [_project_balls(P, L, h)]
    if not feas:
        raise CableError("cables too short to reach: the cables' reach from the robots has no "
                         "common point")
    c = min(feas, key=lambda x: float(np.linalg.norm(x - h)))
    dist = np.linalg.norm(P - c, axis=1)
    return c, [bool(dk >= lk - tol) for dk, lk in zip(dist, L, strict=True)]


def stretch(anchors: np.ndarray, lengths: np.ndarray, c: np.ndarray) -> float:
    """How far C is beyond the reach of its cables (m): the largest |C - p_k| - l_k. A cable
    does not stretch, so a world whose C is more than its tolerance beyond a held cable has
    left the physics; <= 0 while every cable is within its length (-inf without cables)."""
    P = np.asarray(anchors, float).reshape(-1, 3)
    L = np.asarray(lengths, float).reshape(-1)
    if P.shape[0] == 0:
        return -math.inf
    return float(np.max(np.linalg.norm(P - np.asarray(c, float).reshape(1, 3), axis=1) - L))


def _project_balls(P: np.ndarray, L: np.ndarray, h: np.ndarray) -> np.ndarray:
    from scipy.optimize import minimize

    cons = [{"type": "ineq", "fun": (lambda x, k=k: L[k] ** 2 - float((x - P[k]) @ (x - P[k])))}
            for k in range(P.shape[0])]
    r = minimize(lambda x: float((x - h) @ (x - h)), P.mean(axis=0), constraints=cons,
                 method="SLSQP", options={"ftol": 1e-14, "maxiter": 200})
    if not r.success:
        raise CableError("cables too short to reach: no common point of the cables' reach")
    return r.x


# ---------------------------------------------------------------------------------------------
# tension from the robots' own measurements


def tension_from_thrust(thrust_z: float, robot_mass: float, accel_z: float,
                        robot_position: np.ndarray, c: np.ndarray, g: float = 9.81) -> float:
    """Cable tension (N) from a vehicle's vertical force balance: its thrust's vertical
    component thrust_z (N), its mass and vertical acceleration, the cable pulling it toward C:
        m a_z = thrust_z - m g + T u_z,  u = (C - p) / |C - p|."""
    u = np.asarray(c, float) - np.asarray(robot_position, float)
    nu = np.linalg.norm(u)
    if nu < 1e-9 or abs(u[2] / nu) < 1e-3:
        raise CableError("the cable is horizontal: its tension has no vertical effect on the "
                         "vehicle and cannot be read from thrust")
    return float((robot_mass * (accel_z + g) - thrust_z) / (u[2] / nu))


def tension_from_wrench(force: np.ndarray, robot_position: np.ndarray, c: np.ndarray) -> float:
    """Cable tension (N) from the force the cable exerts on an arm's tool (world frame, e.g.
    from the UR's TCP force, payload compensated): its component along the cable toward C."""
    u = np.asarray(c, float) - np.asarray(robot_position, float)
    nu = np.linalg.norm(u)
    if nu < 1e-9:
        raise CableError("robot at C: the cable direction is undefined")
    return float(np.asarray(force, float) @ (u / nu))
