"""The controller's world model of the arm, on Pinocchio.

Kinematics, Jacobians, the lumped-mass gravity torque and the joint-space inertia of an
:class:`~jtservo.robot.spec.ArmSpec`. This is what the controller believes, which need
not be what the plant is (seed §2: the gravity model "necessarily has inaccuracies").

Frames: ``world`` is the base frame (+Z up); ``tool`` sits at the tool point, the
gripper tip, with the axes of frame 7. Jacobians map q̇ (7,) to a twist [v; ω] (6,):
the linear velocity of the tool point, then the angular velocity.

A model holds Pinocchio work data, so it is not safe to share between threads. Poses read
from that data (``data.oMf[i]``, ``data.oMi[i]``) are views that the next call overwrites,
so they are copied; what the algorithms return (the SE3 of ``updateFramePlacement``,
Jacobians, torques) is already a fresh array.
"""

from __future__ import annotations

import eigenpy
import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from jtservo._kernels import rank6_projector
from jtservo._validate import finite_array
from jtservo.exceptions import ShapeError
from jtservo.robot.spec import NJ, ArmSpec, RigidBodyInertia
from jtservo.spatial import quat_from_matrix

Array = NDArray[np.float64]

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
_LOCAL = pin.ReferenceFrame.LOCAL
_Z = np.array([0.0, 0.0, 1.0])

#: Singular values of J below this fraction of the largest count as lost directions.
SINGULAR_VALUE_RTOL = 1e-4

#: Below this squared distance (m²) the elbow angle is undefined (arm straight or
#: shoulder–wrist line vertical) and its Jacobian row is set to zero.
ELBOW_DEGENERATE_M2 = 1e-8

# The points that define the elbow plane: origins of joint frames 2 (shoulder, on the
# base origin), 4 (elbow pitch) and 6 (wrist pitch). Pinocchio numbers joints from 1.
SHOULDER_JOINT, ELBOW_JOINT, WRIST_JOINT = 2, 4, 6


def _pin_inertia(body: RigidBodyInertia) -> pin.Inertia:
    return pin.Inertia(body.mass, body.com, body.inertia)


def gripper_inertia(spec: ArmSpec) -> RigidBodyInertia:
    """The gripper as a lumped mass in frame 7 (a solid cylinder along z7)."""
    g = spec.gripper
    m, r, h = g.mass, g.radius, g.length
    ixx = m * (3 * r * r + h * h) / 12.0
    return RigidBodyInertia(
        m, np.array([0.0, 0.0, spec.tool_plate + g.com]), np.diag([ixx, ixx, 0.5 * m * r * r])
    )


class ArmModel:
    """Kinematics and dynamics of a 7-joint serial arm from its :class:`ArmSpec`.

    Args:
        spec: the arm data.
        payload: extra mass rigidly fixed to link 7, in frame 7 (e.g. the gripper).
    """

    def __init__(self, spec: ArmSpec, payload: RigidBodyInertia | None = None) -> None:
        self.spec = spec
        self.payload = payload
        model = pin.Model()
        model.name = spec.name
        model.gravity = pin.Motion(np.array([0.0, 0.0, -spec.gravity, 0.0, 0.0, 0.0]))
        parent = 0
        lim = spec.limits
        for i in range(NJ):
            R, p = spec.joint_placement(i)
            parent = model.addJoint(
                parent,
                pin.JointModelRZ(),
                pin.SE3(R, p),
                f"joint{i + 1}",
                np.array([lim.torque[i]]),
                np.array([lim.velocity[i]]),
                np.array([lim.lower[i]]),
                np.array([lim.upper[i]]),
            )
            model.appendBodyToJoint(parent, _pin_inertia(spec.links[i]), pin.SE3.Identity())
        if payload is not None:
            model.appendBodyToJoint(parent, _pin_inertia(payload), pin.SE3.Identity())
        tool = pin.SE3(np.eye(3), np.array([0.0, 0.0, spec.tool_length]))
        self._tool_frame = model.addFrame(pin.Frame("tool", parent, tool, pin.FrameType.OP_FRAME))
        self.model = model
        self.data = model.createData()
        self.lower = lim.lower.copy()
        self.upper = lim.upper.copy()
        self.torque_limit = lim.torque.copy()

    # -- one kinematics pass -------------------------------------------------------------

    def _kinematics(self, q: Array) -> None:
        # computeJointJacobians runs forward kinematics as well; one pass serves fk and J.
        pin.computeJointJacobians(self.model, self.data, q)
        pin.updateFramePlacement(self.model, self.data, self._tool_frame)

    def cartesian(self, q: Array) -> tuple[Array, Array, Array]:
        """Tool pose and world Jacobian from one kinematics pass (the servo's hot path).

        Args:
            q: (7,) joint angles, rad; not checked here.

        Returns:
            p_world_tool (3,) m, R_world_tool (3, 3), J_world (6, 7).
        """
        pin.computeJointJacobians(self.model, self.data, q)  # forward kinematics too
        oMf = pin.updateFramePlacement(self.model, self.data, self._tool_frame)
        J = pin.getFrameJacobian(self.model, self.data, self._tool_frame, _LWA)
        return oMf.translation, oMf.rotation, J

    # -- public API ----------------------------------------------------------------------

    def _q(self, q: ArrayLike) -> Array:
        return finite_array("q", q, (NJ,))

    def fk(self, q: ArrayLike) -> tuple[Array, Array]:
        """Forward kinematics of the tool point, seed eq. (2).

        Returns:
            p_world_tool (3,) in m, and quat_world_tool (4,), unit, (w, x, y, z).
        """
        p, R = self.pose(q)
        return p, quat_from_matrix(R)

    def pose(self, q: ArrayLike) -> tuple[Array, Array]:
        """Tool pose as p_world_tool (3,) m and R_world_tool (3, 3)."""
        qa = self._q(q)
        pin.framesForwardKinematics(self.model, self.data, qa)
        oMf = self.data.oMf[self._tool_frame]
        return oMf.translation.copy(), oMf.rotation.copy()

    def jacobian(self, q: ArrayLike) -> Array:
        """World Jacobian J_world (6, 7) of the tool point: [v; ω] in base axes."""
        return self.cartesian(self._q(q))[2]

    def jacobian_tool(self, q: ArrayLike) -> Array:
        """End-effector Jacobian J_tool (6, 7): the tool twist [v; ω] in tool axes."""
        self._kinematics(self._q(q))
        return pin.getFrameJacobian(self.model, self.data, self._tool_frame, _LOCAL)

    def gravity(self, q: ArrayLike) -> Array:
        """τ_gravity(q) (7,), N·m: the joint torque that holds the arm still, seed eq. (1)."""
        return self.gravity_unchecked(self._q(q))

    def gravity_unchecked(self, q: Array) -> Array:
        """:meth:`gravity` for a q already known to be a finite (7,) float array."""
        return pin.computeGeneralizedGravity(self.model, self.data, q)

    def mass_matrix(self, q: ArrayLike) -> Array:
        """Joint-space inertia M(q) (7, 7), kg·m², rigid bodies only (no rotor inertia)."""
        M = pin.crba(self.model, self.data, self._q(q))
        return np.triu(M) + np.triu(M, 1).T

    def nullspace_projector(self, q: ArrayLike, J: Array | None = None) -> Array:
        """Null-space projector I − J⁺J (7, 7), J⁺ = Jᵀ(JJᵀ)⁻¹, seed eq. (6).

        Computed from the eigen-decomposition of JᵀJ: directions whose singular value is
        below ``SINGULAR_VALUE_RTOL`` × the largest are treated as lost, so at a
        singularity the result stays a finite, symmetric, idempotent projector (onto the
        null space plus the lost directions) instead of blowing up.

        Args:
            q: (7,) joint angles, rad.
            J: (6, 7) world Jacobian at q, if already computed.
        """
        if J is None:
            J = self.jacobian(q)
        return nullspace_projector_of(J)

    # -- elbow angle, seed eq. (8) -------------------------------------------------------

    def elbow_points(self, q: ArrayLike) -> tuple[Array, Array, Array]:
        """Shoulder, elbow and wrist points (3,) each, world frame, m."""
        pin.forwardKinematics(self.model, self.data, self._q(q))
        o = self.data.oMi
        return (
            o[SHOULDER_JOINT].translation.copy(),
            o[ELBOW_JOINT].translation.copy(),
            o[WRIST_JOINT].translation.copy(),
        )

    def elbow(self, q: ArrayLike) -> tuple[float, Array]:
        """Elbow angle ψ and its Jacobian row.

        ψ is the angle between the elbow plane (shoulder, elbow and wrist points) and the
        vertical plane through the shoulder and the wrist, measured right-handed about
        the shoulder→wrist axis u, zero when the elbow points up. With p = elbow −
        shoulder and z the world vertical, ψ = atan2(u·(z × p), z·p − (z·u)(u·p)).

        Returns:
            psi in rad, (−π, π]; and dψ/dq (7,), zero where ψ is undefined.
        """
        self._kinematics(self._q(q))
        return self.elbow_after_cartesian()

    def _elbow_vectors(self) -> tuple[Array, Array]:
        """The elbow and the wrist from the shoulder (3,) each, world m, at the last pass."""
        o = self.data.oMi
        s = o[SHOULDER_JOINT].translation
        return o[ELBOW_JOINT].translation - s, o[WRIST_JOINT].translation - s

    def elbow_after_cartesian(self) -> tuple[float, Array]:
        """:meth:`elbow` at the q of the last :meth:`cartesian` call, without a new pass."""
        p, dvec = self._elbow_vectors()
        J_e = pin.getJointJacobian(self.model, self.data, ELBOW_JOINT, _LWA)[:3]
        J_w = pin.getJointJacobian(self.model, self.data, WRIST_JOINT, _LWA)[:3]
        return _elbow_angle_and_row(p, dvec, J_e, J_w)

    def elbow_angle_after_cartesian(self) -> float:
        """ψ alone at the q of the last :meth:`cartesian` call, rad: the first value of
        :meth:`elbow_after_cartesian`, bit for bit, without its Jacobian row (Forward
        Kinematics publishes ψ only; the row is most of the cost)."""
        return _elbow_angle(*self._elbow_vectors())

    def elbow_angle(self, q: ArrayLike) -> float:
        """Elbow angle ψ, rad (see :meth:`elbow`)."""
        return self.elbow(q)[0]

    def augmented_jacobian(self, q: ArrayLike) -> Array:
        """The 7×7 augmented Jacobian J_a of seed eq. (8): J_world with the elbow row."""
        _, _, J = self.cartesian(self._q(q))
        _, row = self.elbow_after_cartesian()
        return np.vstack((J, row))


def nullspace_projector_of(J: Array) -> Array:
    """I − J⁺J for a (6, n) Jacobian, finite at singularities (see ArmModel).

    The projector is the sum of v vᵀ over the eigenvectors v of JᵀJ whose eigenvalue is
    below the cut (the null space plus any lost directions). Away from singularities a
    (6, 7) J has one null vector, and the compiled :func:`jtservo._kernels.rank6_projector`
    gives the same P in a fraction of the time; elsewhere Eigen's self-adjoint solver,
    through eigenpy (half the cost of ``np.linalg.eigh``), does the general case.
    """
    if J.ndim != 2 or J.shape[0] != 6 or not 1 <= J.shape[1] <= 64:
        raise ShapeError("J", f"shape {J.shape}", "(6, n), a Jacobian")
    if not np.all(np.isfinite(J)):
        raise ShapeError("J", "contains NaN or Inf", "finite numbers")
    if J.shape == (6, 7):
        P, ok = rank6_projector(J, SINGULAR_VALUE_RTOL**2)
        if ok:
            return P
    es = eigenpy.SelfAdjointEigenSolver(J.T @ J)
    w = es.eigenvalues()  # ascending
    lost = es.eigenvectors()[:, w <= (SINGULAR_VALUE_RTOL**2) * w[-1]]
    return lost @ lost.T


_ElbowTerms = tuple[float, Array, Array, float, float, float, float]


def _elbow_geometry(p: Array, dvec: Array) -> _ElbowTerms:
    """ψ's terms from the elbow p and the wrist dvec (both from the shoulder, m): the
    shoulder→wrist length L and unit u, z × p, z·u, u·p, and ψ = atan2(Y, X)'s Y, X."""
    L = float(np.linalg.norm(dvec))
    u = dvec / L
    # z × p for z = (0, 0, 1), written out: np.cross costs ~20 µs a call.
    zp = np.array([-p[1], p[0], 0.0])
    zu, up = float(u[2]), float(u @ p)
    Y = float(u @ zp)
    X = float(p[2]) - zu * up
    return L, u, zp, zu, up, Y, X


def _elbow_angle(p: Array, dvec: Array) -> float:
    """ψ alone (0 where it is undefined), computed as :func:`_elbow_angle_and_row` does."""
    *_, Y, X = _elbow_geometry(p, dvec)
    if X * X + Y * Y < ELBOW_DEGENERATE_M2:
        return 0.0
    return float(np.arctan2(Y, X))


def _elbow_angle_and_row(p: Array, dvec: Array, J_e: Array, J_w: Array) -> tuple[float, Array]:
    L, u, zp, zu, up, Y, X = _elbow_geometry(p, dvec)
    uz = np.array([u[1], -u[0], 0.0])  # u × z, written out
    r2 = X * X + Y * Y
    if r2 < ELBOW_DEGENERATE_M2:
        return 0.0, np.zeros(J_e.shape[1])
    # d u = (I − u uᵀ) d(wrist) / L; d p = d(elbow); the shoulder is fixed.
    Du = (J_w - np.outer(u, u @ J_w)) / L
    gY = zp @ Du + uz @ J_e
    gX = J_e[2] - up * Du[2] - zu * (p @ Du) - zu * (u @ J_e)
    return float(np.arctan2(Y, X)), (X * gY - Y * gX) / r2
