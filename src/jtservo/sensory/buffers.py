"""The sensors' common memory: the vision's (seed Figure 8: image pairs, the centroid,
the ball) and the force/torque sensor's.

Same schema machinery as the Servo Level (:mod:`jtservo.servo.buffers`). The image size
is the camera's, so the vision's layouts are generated for it (:func:`schemas`).
"""

from __future__ import annotations

from jtservo.rcs.schema import Field, RecordSchema

NAMES = ("camera_pair", "ball_image", "ball_state")
PROCESSES = ("image_processing", "ball_world_model")

#: The force/torque sensor's readings (the contact experiment's, under the table's
#: plate), written by its interface where the work cell has one: in real time the
#: plant's process, every controller tick. No process of the servo reads it (the seed's
#: compliance comes from the law, not from a force loop); it is there for the record
#: and for ROS 2 (``/ft_sensor``).
FT_SENSOR = RecordSchema(
    "ft_sensor",
    (
        Field("force", (3,), "f8", "force on the plate's top, sensor frame, N"),
        Field("torque", (3,), "f8", "moment about the sensor site, sensor frame, N·m"),
    ),
    "the force/torque sensor's interface; t_sample is the reading's time",
)


def schemas(width: int, height: int) -> tuple[RecordSchema, ...]:
    """The vision's records for a ``width`` × ``height`` camera (pixels)."""
    pair = RecordSchema(
        "camera_pair",
        (
            Field("image_a", (height, width), "u1", "first image of the field, grey, row 0 top"),
            Field("image_b", (height, width), "u1", "second image, one frame later"),
            Field("t_a", (), "f8", "exposure of image_a, s", True),
            Field("t_b", (), "f8", "exposure of image_b, s", True),
            Field("index", (), "i8", "pair number since the start"),
        ),
        "frame grabber → Image Processing; t_sample is the mid time of the two exposures",
    )
    image = RecordSchema(
        "ball_image",
        (
            Field("x_px", (), "f8", "centroid, pixels to the right of the left edge"),
            Field("y_px", (), "f8", "centroid, pixels down from the top edge"),
            Field("pixels", (), "i8", "thresholded pixels in the region of interest"),
            Field("valid", (), "u1", "1: a ball-sized blob was found"),
            Field("index", (), "i8", "the image pair's number"),
            Field("far_x_px", (), "f8", "the blob's pixel highest up the slope, x"),
            Field("far_y_px", (), "f8", "the blob's pixel highest up the slope, y"),
            Field("clipped", (), "u1", "1: the blob runs into the region's bottom edge"),
            Field("merged", (), "u1", "1: the blob is joined with the cup's, coming in there"),
            Field("cap_x_px", (), "f8", "centroid of the blob's far cap, x"),
            Field("cap_y_px", (), "f8", "centroid of the blob's far cap, y"),
        ),
        "Image Processing → Ball World Model; t_sample is the pair's mid time",
    )
    state = RecordSchema(
        "ball_state",
        (
            Field("valid", (), "u1", "1: this update saw the ball (p_world is new)"),
            Field("count", (), "i8", "samples accepted in this track (this roll)"),
            Field("p_world", (3,), "f8", "ball centre P_n, world, m"),
            Field("p_prev_world", (3,), "f8", "previous sample P_{n-1}, world, m"),
            Field("dt_s", (), "f8", "time between P_{n-1} and P_n, s"),
            Field("v_world", (3,), "f8", "(P_n − P_{n-1}) / dt, world, m/s"),
            Field("p_board", (3,), "f8", "P_n in the taught board frame (u, v, n), m"),
            Field("p_prev_board", (3,), "f8", "P_{n-1} in the taught board frame, m"),
            Field("v_board", (3,), "f8", "velocity in the board frame, m/s"),
            Field("index", (), "i8", "the image pair's number"),
            Field("period_s", (), "f8", "the vision's update period, s"),
        ),
        "Ball World Model → Primitive Execution; t_sample is P_n's time",
    )
    return pair, image, state
