"""What the Servo Level's processes need to build themselves: ages, times, files.

Picklable, so a spawned OS process (a board of the real-time executor) builds its
processes from it. The composition root (:mod:`jtservo.system`) makes one from the
system config's ``servo_period_s``, ``[execution]`` and ``[interface]`` tables.
"""

from __future__ import annotations

from typing import Annotated, Any

from jtservo.robot import k1607
from jtservo.robot.interface import Interface, interface
from jtservo.robot.model import ArmModel
from jtservo.servo.exceptions import InvalidCommandError
from jtservo.servo.params import ServoFile, ServoParams
from jtservo.settings import OptionalPath, Real, SettingsBase, settings

_AGE = Annotated[float, Real(0.0, 10.0, "s")]


@settings
class ServoSettings(SettingsBase):
    """The Servo Level's settings.

    Attributes:
        servo_file: servo parameter file (None: the packaged one).
        period_s: the servo period (the RRC cycle), s; sets the compensator's sampling.
        max_feedback_age_s: Execution holds the arm if the joint feedback it would use
            was sampled longer ago than this, s.
        max_kinematics_age_s: the same for the Cartesian feedback, s.
        max_model_age_s: the most a Jacobian, gravity or projector value may age, s.
        max_excmd_age_s: the most the Job Assigner's Excmd may age (it is reissued every
            cycle, so an old one means the Job Assigner is dead), s.
        max_switch_s: a mode switch whose processes have not all produced output by
            then is abandoned (the old mode stays), s.
        switch_blend_s: a mode switch fades the torque difference out over this time, s.
        reply_timeout_s: how long RRC Communications waits for the controller's reply;
            then it sends again (a lost packet) and counts a timeout, s.
        interface_overrides: timing changes to the K-1607 interface data (name, s).
        servo_overrides: :class:`ServoParams` fields to override (name, value).
    """

    error = InvalidCommandError
    servo_file: OptionalPath = None
    period_s: Annotated[float, Real(1e-4, 0.1, "s")] = 0.005
    max_feedback_age_s: _AGE = 0.02
    max_kinematics_age_s: _AGE = 0.03
    max_model_age_s: _AGE = 0.1
    max_excmd_age_s: _AGE = 0.02
    max_switch_s: Annotated[float, Real(0.0, 60.0, "s")] = 1.0
    switch_blend_s: _AGE = 0.1
    reply_timeout_s: Annotated[float, Real(0.0, 1.0, "s")] = 0.02
    interface_overrides: tuple[tuple[str, float], ...] = ()
    servo_overrides: tuple[tuple[str, Any], ...] = ()

    def __post_init__(self) -> None:
        # An age limit below one servo period holds the arm for ever: the newest
        # feedback is already that old when Execution reads it.
        for name in ("max_feedback_age_s", "max_kinematics_age_s", "max_excmd_age_s"):
            value = getattr(self, name)
            if value < self.period_s:
                raise InvalidCommandError(
                    name,
                    f"{value} s",
                    f"at least the servo period ({self.period_s} s): fresher feedback "
                    "never exists, and the arm would never leave its brakes",
                )

    def interface(self) -> Interface:
        """The K-1607 interface data with this config's overrides."""
        base = interface()
        return base.replace(**dict(self.interface_overrides)) if self.interface_overrides else base

    def model(self) -> ArmModel:
        """The controller's world model: nominal K-1607 data with the gripper."""
        return k1607.nominal(with_gripper=True)

    def servo_params(self) -> ServoParams:
        """The servo law's parameters at this period.

        Raises:
            InvalidCommandError: a bad servo file, or one whose ``period_s`` is not this
                period (the servo runs at the config's: a file that says otherwise was
                written for another config).
        """
        over = {"period": self.period_s, **dict(self.servo_overrides)}
        if self.servo_file is None:  # the packaged file: its period is the seed's default
            return ServoParams.load(k1607.spec(), None, **over)
        file = ServoFile.load(self.servo_file)
        if abs(file.period_s - self.period_s) > 1e-12:
            raise InvalidCommandError(
                "period_s",
                f"{file.period_s} s",
                f"the config's servo_period_s, {self.period_s} s",
            )
        return ServoParams.from_file(k1607.spec(), file, **over)
