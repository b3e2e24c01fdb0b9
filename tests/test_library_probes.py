"""The library refuses bad arguments with a named jtservo exception, the raw
constructors included (the library probes of the robustness campaign)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from jtservo.exceptions import InvalidInputError, JtservoError
from jtservo.primitive.motion import JointMotion
from jtservo.robot import k1607
from jtservo.robot.model import nullspace_projector_of
from jtservo.servo.command import ServoCommand
from jtservo.servo.gains import FREE_SPACE
from jtservo.servo.law import JacobianTransposeServo
from jtservo.servo.params import ServoParams
from jtservo.servo.terms import JointCentering
from jtservo.sim.loop import ClosedLoop
from jtservo.sim.plant import Plant


def _loop(period: float | None = None) -> ClosedLoop:
    servo = JacobianTransposeServo(k1607.nominal(with_gripper=True), ServoParams.load(k1607.spec()))
    return ClosedLoop(Plant(k1607.spec()), servo, period=period)


SHEAR = np.array([[1.0, 0.5, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
PROBES = {
    "an unknown mode": lambda: ServoCommand(mode="bogus"),
    "a NaN goal": lambda: ServoCommand("world", FREE_SPACE, p_desired=[math.nan, 0.0, 0.5]),
    "a sheared goal orientation": lambda: ServoCommand("world", FREE_SPACE, R_desired=SHEAR),
    "a reflected object frame": lambda: ServoCommand(
        "object", FREE_SPACE, R_world_object=np.diag([1.0, 1.0, -1.0])
    ),
    "a goal of the wrong shape": lambda: ServoCommand("world", FREE_SPACE, p_desired=[0.0, 1.0]),
    "a NaN elbow goal": lambda: ServoCommand("world", FREE_SPACE, elbow_desired=math.nan),
    "a NaN servo period": lambda: _loop(period=math.nan),
    "a run of forever": lambda: _loop().run(math.inf),
    "a run of minus one second": lambda: _loop().run(-1.0),
    "a negative seed": lambda: k1607.spec().perturbed(seed=-1),
    "a 5×7 Jacobian": lambda: nullspace_projector_of(np.zeros((5, 7))),
    "a NaN Jacobian": lambda: nullspace_projector_of(np.full((6, 7), math.nan)),
    "an infinite centre": lambda: JointCentering(50.0, math.inf),
    "joint gains of None": lambda: JointMotion(np.zeros(7), 2.0, None),
}


@pytest.mark.parametrize("probe", list(PROBES))
def test_a_bad_argument_raises_a_named_error(probe):
    with pytest.raises(JtservoError) as e:
        PROBES[probe]()
    assert isinstance(e.value, InvalidInputError) or type(e.value).__module__.startswith("jtservo")


def test_good_arguments_still_build():
    cmd = ServoCommand("world", FREE_SPACE, p_desired=[0.7, 0.0, 0.5], R_desired=np.eye(3))
    assert cmd.p_desired.dtype == np.float64
    assert nullspace_projector_of(np.zeros((6, 7))).shape == (7, 7)
    assert JointMotion(np.zeros(7), 2.0).gains == "joint_high"
    a, b = k1607.spec().perturbed(seed=0), k1607.spec().perturbed(seed=np.int64(0))
    assert [x.mass for x in a.links] == [x.mass for x in b.links]
