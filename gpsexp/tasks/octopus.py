"""Octopus arm (paper Appendix B, Section 5.1; after Engel et al. 2005) as a MuJoCo tendon network.

Geometry (rest pose, plane x-y, arm along +x, gravity off, contacts off): vertices v_i a/b at
x_i = i * segment_length, y = +-w_i / 2, i = 0..6, with widths w_i tapering linearly from
``width_base`` to ``width_tip``. Chamber k (k = 1..6) is the quadrilateral
(v_{k-1}b, v_k b, v_k a, v_{k-1}a), counter-clockwise, so its signed area is positive at rest.

Degrees of freedom (nq = nv = 25, dX = 50):
* ``base``: a body with a hinge about z at the midpoint of the first edge (the fixed point); it
  carries sites v0a, v0b at +-w_0/2, so the first edge is rigid and its orientation is 1 DoF.
* 12 vertex bodies p{1..6}{a,b}, each a CHILD OF THE WORLD with two slide joints (x, y) and a
  point mass. A vertex's world position is its rest position plus (q_x, q_y), so the tip (the
  mean of sites p6a and p6b, the midpoint of the last chamber's outer edge) is LINEAR in qpos:
  its Jacobian is constant and the Gauss-Newton Hessian of the point cost is exact.
  qpos0 = 0 is the straight rest pose.

Tendons (spatial, site to site; qpos order of the state: [base hinge, p1a x, p1a y, p1b x, ...]):
* 12 longitudinal edges (v_{k-1}a-v_k a, v_{k-1}b-v_k b) and 6 transverse edges (v_k a-v_k b),
  each a passive spring (stiffness E/L0) with damping, plus a muscle;
* 12 passive diagonals (two per chamber) that resist shear;
* every tendon is length limited to [lo, hi] * L0 (soft MuJoCo limits), which stops the
  collapse of edges and, with the diagonals, keeps the chambers from shearing flat and inverting.

Actions (dU = 19): 18 edge muscles (``general`` actuators on the edges, ctrl = activation in
[0, 1], force = -Fmax * activation, i.e. contraction only; dyntype none, so no activation state)
followed by one base motor (ctrl in [-1, 1], torque = base_gear * ctrl) on the hinge: the first
edge is rigid, so "its muscle" is the base rotation. Order: long_a_1..6, long_b_1..6, trans_1..6,
base. Fmax is ``fmax_long`` on longitudinal edges and ``fmax_trans * w_k / width_base`` on
transverse ones (equal forces on short edges collapsed them in the prototype).

Water: viscous drag as slide-joint damping on every vertex (``drag``), integrated implicitly by
``implicitfast``. Physics timestep 0.005 s: the tendon limits are soft constraints whose time
constant must be >= 2 timesteps, and at 0.01 s they overshoot twice as far (up to 0.15 L0 in
impacts) as at 0.005 s (<= 0.075 L0). The task YAML uses frame_skip 10, i.e. a 20 Hz control
rate dt = 0.05 s, and T = 100 (5 s); the arm settles within about 1 s.

Limits (multiples of L0): longitudinal [0.6, 1.4], transverse [0.85, 1.3], diagonals [0.8, 1.1].
With the looser [0.5, 1.6] everywhere, bang-bang activations sheared chambers flat and
flipped them into their mirror image (an equilibrium of distance-only springs). The limits are
not a proof of non-inversion (box bounds on the six lengths of a chamber guarantee it only if
every chamber triangle stays strictly non-degenerate, which would need, e.g., longitudinal
>= 0.76 L0 and diagonals <= 1.02 L0 and leaves the arm too stiff to curl); non-inversion and
non-folding are checked empirically by the stress test (measured: chamber areas 0.49-1.22 of rest
over 60 sequences of 20 s of random and bang-bang activations).

Target (default (1.2, 1.2), the world site ``target``, editable per condition): 1.70 from the
fixed point, while the arm fully contracted but straight is 1.8 long, so reaching it needs the
arm to curl (about 100 degrees); the straight arm's tip (3, 0) is 2.16 away.

Chamber areas are not conserved (no pressure model): a documented approximation of the original
arm, whose chambers keep a constant area. ``chamber_areas``, ``edge_lengths`` and
``outline_self_intersects`` are the checks the tests use to show that the arm neither inverts a
chamber nor folds through itself.
"""
from __future__ import annotations

import numpy as np

__all__ = ["build_mjcf", "rest_vertices", "vertex_positions", "chamber_areas", "edge_lengths",
           "outline_self_intersects", "EDGES", "N_CHAMBERS", "actuator_names"]

N_CHAMBERS = 6


def _widths(n: int, width_base: float, width_tip: float) -> np.ndarray:
    return np.linspace(width_base, width_tip, n + 1)


def rest_vertices(n_chambers: int = N_CHAMBERS, segment_length: float = 0.5, width_base: float = 0.5,
                  width_tip: float = 0.25) -> np.ndarray:
    """Rest positions (n+1, 2, 2): [i, side (0 = a, +y; 1 = b, -y), xy] of vertex v_i."""
    w = _widths(n_chambers, width_base, width_tip)
    x = segment_length * np.arange(n_chambers + 1)
    V = np.empty((n_chambers + 1, 2, 2))
    V[:, 0, 0] = V[:, 1, 0] = x
    V[:, 0, 1], V[:, 1, 1] = w / 2, -w / 2
    return V


def _edges(n: int) -> dict:
    """Vertex index pairs ((i, side), (j, side)) of each tendon family."""
    return {
        "long_a": [((k - 1, 0), (k, 0)) for k in range(1, n + 1)],
        "long_b": [((k - 1, 1), (k, 1)) for k in range(1, n + 1)],
        "trans": [((k, 0), (k, 1)) for k in range(1, n + 1)],
        "diag_ab": [((k - 1, 0), (k, 1)) for k in range(1, n + 1)],
        "diag_ba": [((k - 1, 1), (k, 0)) for k in range(1, n + 1)],
    }


EDGES = _edges(N_CHAMBERS)
# Length limits as (lo, hi) multiples of the rest length (see the module docstring).
LONG_RANGE = (0.6, 1.4)
TRANS_RANGE = (0.85, 1.3)
DIAG_RANGE = (0.8, 1.1)
_SIDE = "ab"


def actuator_names(n_chambers: int = N_CHAMBERS) -> list:
    """Actuator order: long_a_1..n, long_b_1..n, trans_1..n, base."""
    return ([f"long_a_{k}" for k in range(1, n_chambers + 1)] + [f"long_b_{k}" for k in range(1, n_chambers + 1)]
            + [f"trans_{k}" for k in range(1, n_chambers + 1)] + ["base"])


def _site(i: int, s: int) -> str:
    return f"v{i}{_SIDE[s]}" if i == 0 else f"p{i}{_SIDE[s]}"


def _check_positive(**kw) -> None:
    for k, v in kw.items():
        if not np.isfinite(v) or v <= 0:
            raise ValueError(f"octopus: {k} must be a positive finite number, got {v}")


def build_mjcf(n_chambers: int = N_CHAMBERS, segment_length: float = 0.5, width_base: float = 0.5,
               width_tip: float = 0.25, vertex_mass: float = 0.1, drag: float = 1.0,
               edge_modulus: float = 30.0, edge_damping: float = 1.0, diag_modulus: float = 10.0,
               diag_damping: float = 0.5, long_range=LONG_RANGE, trans_range=TRANS_RANGE,
               diag_range=DIAG_RANGE, limit_solref=(0.01, 1.0), limit_solimp=(0.95, 0.99, 0.001),
               fmax_long: float = 15.0, fmax_trans: float = 15.0, base_gear: float = 5.0,
               base_stiffness: float = 1.0, base_damping: float = 0.5, base_inertia: float = 0.01,
               timestep: float = 0.005, target=(1.2, 1.2)) -> str:
    """MJCF string of the octopus arm (see the module docstring for the construction).

    Edge stiffness is modulus / L0; ``length_range``/``diag_range`` are (lo, hi) multiples of the
    rest length L0 for edges/diagonals. ``target`` (x, y) places the world site ``target``.
    """
    n = int(n_chambers)
    if n < 1:
        raise ValueError(f"octopus: n_chambers must be >= 1, got {n_chambers}")
    _check_positive(segment_length=segment_length, width_base=width_base, width_tip=width_tip,
                    vertex_mass=vertex_mass, drag=drag, edge_modulus=edge_modulus, diag_modulus=diag_modulus,
                    fmax_long=fmax_long, fmax_trans=fmax_trans, base_gear=base_gear,
                    base_inertia=base_inertia, timestep=timestep)
    for name, v in (("edge_damping", edge_damping), ("diag_damping", diag_damping),
                    ("base_stiffness", base_stiffness), ("base_damping", base_damping)):
        if not np.isfinite(v) or v < 0:
            raise ValueError(f"octopus: {name} must be >= 0, got {v}")
    ranges = {"long": long_range, "trans": trans_range, "diag": diag_range}
    for name, r in (("long_range", long_range), ("trans_range", trans_range), ("diag_range", diag_range)):
        lo, hi = (float(v) for v in r)
        if not 0 < lo < 1 < hi:
            raise ValueError(f"octopus: {name} must be (lo, hi) with 0 < lo < 1 < hi, got {tuple(r)}")
    tx, ty = (float(v) for v in target)
    solref = " ".join(f"{float(v):.10g}" for v in limit_solref)
    solimp = " ".join(f"{float(v):.10g}" for v in limit_solimp)
    V = rest_vertices(n, segment_length, width_base, width_tip)
    w = _widths(n, width_base, width_tip)
    r = 0.02 * width_base  # drawing radius

    def xyz(p):
        return f"{p[0]:.10g} {p[1]:.10g} 0"

    bodies = []
    for i in range(1, n + 1):
        for s in (0, 1):
            nm = _site(i, s)
            bodies.append(
                f'    <body name="{nm}" pos="{xyz(V[i, s])}">\n'
                f'      <joint name="{nm}_x" type="slide" axis="1 0 0" damping="{drag}"/>\n'
                f'      <joint name="{nm}_y" type="slide" axis="0 1 0" damping="{drag}"/>\n'
                f'      <inertial pos="0 0 0" mass="{vertex_mass}" diaginertia="1e-4 1e-4 1e-4"/>\n'
                f'      <geom type="sphere" size="{1.5 * r:.6g}" rgba="0.9 0.5 0.3 1"/>\n'
                f'      <site name="{nm}" size="{r:.6g}"/>\n'
                f'    </body>')
    tendons, actuators = [], []
    fam = _edges(n)
    for family, pairs in fam.items():
        diag = family.startswith("diag")
        lo, hi = (float(v) for v in ranges[family.split("_")[0]])
        E, damp = (diag_modulus, diag_damping) if diag else (edge_modulus, edge_damping)
        for k, (a, b) in enumerate(pairs, start=1):
            L0 = float(np.linalg.norm(V[a] - V[b]))
            color = "0.5 0.5 0.8 0.5" if diag else "0.8 0.2 0.2 1"
            tendons.append(
                f'    <spatial name="{family}_{k}" stiffness="{E / L0:.10g}" damping="{damp}" '
                f'springlength="{L0:.10g}" limited="true" range="{lo * L0:.10g} {hi * L0:.10g}" '
                f'solreflimit="{solref}" solimplimit="{solimp}" '
                f'width="{r / 2:.6g}" rgba="{color}">\n'
                f'      <site site="{_site(*a)}"/><site site="{_site(*b)}"/>\n'
                f'    </spatial>')
    for family in ("long_a", "long_b", "trans"):
        for k in range(1, n + 1):
            fmax = fmax_long if family != "trans" else fmax_trans * w[k] / width_base
            actuators.append(
                f'    <general name="{family}_{k}" tendon="{family}_{k}" ctrllimited="true" ctrlrange="0 1" '
                f'dyntype="none" gaintype="fixed" gainprm="{-fmax:.10g}" biastype="none"/>')
    actuators.append(f'    <motor name="base" joint="base" gear="{base_gear}" ctrllimited="true" ctrlrange="-1 1"/>')
    span = n * segment_length
    return f"""<mujoco model="octopus">
  <compiler angle="radian"/>
  <option timestep="{timestep}" integrator="implicitfast" gravity="0 0 0">
    <flag contact="disable"/>
  </option>
  <visual><global offwidth="640" offheight="480"/></visual>
  <worldbody>
    <light pos="{span / 2} 0 {3 * span}" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" pos="{span / 2} 0 -0.1" size="{2 * span} {2 * span} 0.1" rgba="0.2 0.3 0.4 1"/>
    <camera name="top" pos="{0.45 * span:.6g} 0 {1.4 * span:.6g}" xyaxes="1 0 0 0 1 0" fovy="45"/>
    <site name="target" pos="{tx} {ty} 0" size="{3 * r:.6g}" rgba="0.1 0.9 0.1 1"/>
    <body name="base" pos="0 0 0">
      <joint name="base" type="hinge" axis="0 0 1" stiffness="{base_stiffness}" damping="{base_damping}"/>
      <inertial pos="0 0 0" mass="{vertex_mass}" diaginertia="{base_inertia} {base_inertia} {base_inertia}"/>
      <geom type="capsule" fromto="0 {w[0] / 2:.10g} 0 0 {-w[0] / 2:.10g} 0" size="{r:.6g}" rgba="0.3 0.3 0.3 1"/>
      <site name="v0a" pos="0 {w[0] / 2:.10g} 0" size="{r:.6g}"/>
      <site name="v0b" pos="0 {-w[0] / 2:.10g} 0" size="{r:.6g}"/>
    </body>
{chr(10).join(bodies)}
  </worldbody>
  <tendon>
{chr(10).join(tendons)}
  </tendon>
  <actuator>
{chr(10).join(actuators)}
  </actuator>
</mujoco>
"""


# -- geometry checks on states ------------------------------------------------------------------

def vertex_positions(X: np.ndarray, n_chambers: int = N_CHAMBERS, segment_length: float = 0.5,
                     width_base: float = 0.5, width_tip: float = 0.25) -> np.ndarray:
    """World vertex positions (..., n+1, 2, 2) from states X (..., dX) (or qpos (..., nq)).

    qpos = [base angle, then (x, y) slides of p1a, p1b, p2a, ...]; the builder's joint order.
    """
    X = np.asarray(X, dtype=np.float64)
    n = int(n_chambers)
    nq = 1 + 4 * n
    if X.shape[-1] not in (nq, 2 * nq):
        raise ValueError(f"octopus: states need {nq} (qpos) or {2 * nq} (state) entries, got {X.shape[-1]}")
    V0 = rest_vertices(n, segment_length, width_base, width_tip)
    out = np.empty(X.shape[:-1] + V0.shape)
    th = X[..., 0]
    c, s = np.cos(th), np.sin(th)
    for side in (0, 1):
        y0 = V0[0, side, 1]
        out[..., 0, side, 0] = -s * y0
        out[..., 0, side, 1] = c * y0
    out[..., 1:, :, :] = V0[1:] + X[..., 1:nq].reshape(X.shape[:-1] + (n, 2, 2))
    return out


def chamber_areas(V: np.ndarray) -> np.ndarray:
    """Signed areas (..., n) of chambers (v_{k-1}b, v_k b, v_k a, v_{k-1}a) (shoelace), V (..., n+1, 2, 2).

    Positive for the counter-clockwise (non-inverted) chamber.
    """
    P = np.stack([V[..., :-1, 1, :], V[..., 1:, 1, :], V[..., 1:, 0, :], V[..., :-1, 0, :]], axis=-2)
    x, y = P[..., 0], P[..., 1]
    return 0.5 * np.sum(x * np.roll(y, -1, axis=-1) - np.roll(x, -1, axis=-1) * y, axis=-1)


def edge_lengths(V: np.ndarray) -> dict:
    """Tendon lengths per family {"long_a", "long_b", "trans", "diag_ab", "diag_ba"}: (..., n) each."""
    n = V.shape[-3] - 1
    out = {}
    for family, pairs in _edges(n).items():
        A = np.stack([V[..., i, s, :] for (i, s), _ in pairs], axis=-2)
        B = np.stack([V[..., j, s, :] for _, (j, s) in pairs], axis=-2)
        out[family] = np.linalg.norm(A - B, axis=-1)
    return out


def _segments_cross(p1, p2, q1, q2) -> np.ndarray:
    """Proper crossing of segments p1p2 and q1q2 (broadcast over leading axes, last axis xy)."""
    def orient(a, b, c):
        return (b[..., 0] - a[..., 0]) * (c[..., 1] - a[..., 1]) - (b[..., 1] - a[..., 1]) * (c[..., 0] - a[..., 0])

    d1, d2 = orient(q1, q2, p1), orient(q1, q2, p2)
    d3, d4 = orient(p1, p2, q1), orient(p1, p2, q2)
    return (d1 * d2 < 0) & (d3 * d4 < 0)


def outline_self_intersects(V: np.ndarray) -> np.ndarray:
    """True (...) where the arm's outline (a side, tip edge, b side, base edge) crosses itself.

    The outline is the closed polygon v0a..v_n a, v_n b..v0b; non-adjacent segments must not cross.
    """
    ring = np.concatenate([V[..., :, 0, :], V[..., ::-1, 1, :]], axis=-2)  # (..., 2(n+1), 2)
    m = ring.shape[-2]
    start, end = ring, np.roll(ring, -1, axis=-2)
    bad = np.zeros(V.shape[:-3], dtype=bool)
    for i in range(m):
        for j in range(i + 2, m):
            if i == 0 and j == m - 1:
                continue  # adjacent through the closing segment
            bad |= _segments_cross(start[..., i, :], end[..., i, :], start[..., j, :], end[..., j, :])
    return bad

