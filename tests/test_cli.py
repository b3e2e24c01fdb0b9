"""The command line: bad input exits 2 with a one-line error naming what is wrong, no
traceback and no record; the commands' summaries; `demo --quick` end to end and the
figures `jtservo plot` draws again from its record alone."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from jtservo.cli import EXIT_BAD_INPUT, main


def _one_line_error(capsys, *needles: str) -> str:
    err = capsys.readouterr().err
    assert err.startswith("jtservo: error:"), err
    assert "Traceback" not in err
    assert len(err.strip().splitlines()) == 1, err
    for n in needles:
        assert n in err, (n, err)
    return err


@pytest.mark.parametrize(
    ("argv", "needles"),
    [
        (["demo", "--out", "/dev/null/x"], ["--out"]),
        (["timing", "--duration", "1000"], ["--duration", "600"]),
        (["run", "--duration", "-1"], ["--duration"]),
        (["timing", "--duration", "nan"], ["--duration", "finite"]),
        (["run", "--duration", "abc"], ["--duration"]),
        (["nope"], ["nope"]),
        (["contact", "--slide", "2"], ["--slide", "0.25"]),
        (["demo", "--catches", "0"], ["catches", "1 to 1000"]),
    ],
)
def test_bad_options_exit_2_with_one_line(argv, needles, capsys):
    assert main(argv) == EXIT_BAD_INPUT
    _one_line_error(capsys, *needles)


# -- the four cases: a bad pose, an unknown object, a bad task file, a missing file


@pytest.mark.parametrize(
    ("argv", "needles"),
    [
        (["move", "--to", "nan", "0", "1"], ["step[0].position", "finite"]),
        (["move", "--to", "3", "0", "1"], ["reach"]),
        (["move", "--offset", "0", "0", "0.05", "--quat", "2", "0", "0", "0"], ["quaternion"]),
        (
            ["move", "--joints-deg", "0", "0", "0", "0", "0", "0", "400", "--duration", "30"],
            ["q_goal[6]", "168"],
        ),
        (["move", "--offset", "0", "0", "0.05", "--duration", "-1"], ["duration_s"]),
        (["move"], ["exactly one of --to, --offset, --joints-deg"]),
    ],
)
def test_a_bad_pose_exits_2_naming_it_and_records_nothing(argv, needles, capsys, tmp_path):
    out = tmp_path / "run"
    assert main([*argv, "--out", str(out)]) == EXIT_BAD_INPUT
    _one_line_error(capsys, *needles)
    assert not (out / "run.mcap").exists()


def test_an_unknown_object_exits_2_naming_it(capsys, tmp_path):
    out = tmp_path / "run"
    code = main(["move", "--offset", "0", "0", "-0.05", "--gains", "glass_vase", "--out", str(out)])
    assert code == EXIT_BAD_INPUT
    _one_line_error(capsys, "glass_vase")
    assert not (out / "run.mcap").exists()


@pytest.mark.parametrize(
    ("text", "needles"),
    [
        ("[[step]\n", ["TOML"]),
        ('[[step]]\ntype = "move"\noffset = [0, 0, 0.1]\nspeed = 3\n', ["step[0]", "speed"]),
        ('[[step]]\ntype = "teleport"\n', ["step[0].type", "move, joint or dwell"]),
        ('[[step]]\ntype = "move"\noffset = [0, 0]\nduration_s = 1\n', ["step[0].offset"]),
        (
            '[[step]]\ntype = "move"\noffset = [0,0,-0.1]\ncontact = "jelly"\nduration_s = 1\n',
            ["jelly"],
        ),
    ],
)
def test_a_bad_task_file_exits_2_naming_the_step_and_key(text, needles, capsys, tmp_path):
    task = tmp_path / "task.toml"
    task.write_text(text)
    out = tmp_path / "run"
    assert main(["run", str(task), "--out", str(out)]) == EXIT_BAD_INPUT
    _one_line_error(capsys, *needles)
    assert not (out / "run.mcap").exists()


@pytest.mark.parametrize(
    ("argv", "needles"),
    [
        (["run", "/no/such/task.toml"], ["task file", "/no/such/task.toml", "does not exist"]),
        (["plot", "/no/such/run.mcap"], ["/no/such/run.mcap"]),
        (["catch", "--layout", "/no/such/pins.toml"], ["--layout"]),
        (["timing", "--config", "/no/such/config.toml"], ["config"]),
        # A bare name that is not a packaged example: the examples are listed.
        (["run", "free_spac"], ["task file", "free_spac", "free_space, table_contact"]),
        (["catch", "--vision", "fast_cam"], ["--vision", "fast_cam", "fast_camera"]),
    ],
)
def test_a_missing_file_exits_2_naming_it(argv, needles, capsys, tmp_path):
    assert main([*argv, "--out", str(tmp_path / "o")]) == EXIT_BAD_INPUT
    _one_line_error(capsys, *needles)


def test_plot_of_a_file_that_is_not_a_record_exits_2(capsys, tmp_path):
    bad = tmp_path / "run.mcap"
    bad.write_bytes(b"not an mcap file at all")
    assert main(["plot", str(bad), "--out", str(tmp_path / "o")]) == EXIT_BAD_INPUT
    _one_line_error(capsys, "run.mcap")


def _bad_config(tmp_path, text):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    return str(path)


@pytest.mark.parametrize(
    ("make_config", "names"),
    [
        (lambda tmp: "no-such-preset", "config"),
        (lambda tmp: _bad_config(tmp, "processes = [oops"), "TOML"),
        (
            lambda tmp: _bad_config(
                tmp,
                "[processes]\nwarp_drive = { free = true, exec_s = 0.001 }\n"
                '[[processors]]\nname = "b"\nprocesses = ["warp_drive"]\n',
            ),
            "unknown process 'warp_drive'",
        ),
    ],
)
def test_timing_with_a_bad_config_exits_2_and_names_it(make_config, names, capsys, tmp_path):
    code = main(["timing", "--config", make_config(tmp_path), "--out", str(tmp_path / "o")])
    assert code == EXIT_BAD_INPUT
    _one_line_error(capsys, names)


def test_every_command_has_help_with_an_example(capsys):
    for cmd in ("demo", "move", "run", "contact", "catch", "teach", "timing", "plot", "bench"):
        assert main([cmd, "--help"]) == 0
        text = capsys.readouterr().out
        assert "Examples" in text and f"jtservo {cmd}" in text, cmd
        assert "--json" in text, cmd


def test_timing_json_reports_the_seed_loop_and_records_it(capsys, tmp_path):
    assert main(["timing", "--json", "--duration", "0.3", "--out", str(tmp_path)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["around_the_loop_ms"] == 15.0
    assert out["processes"]["nullspace"] == pytest.approx(17.6)
    assert out["config"]["processors"]["board2"] == ["joint_feedback", "execution"]
    names = {f.split("/")[-1] for f in out["figures"]}
    assert {"fig3_timing_seed.png", "around_the_loop_seed.png"} <= names
    assert (tmp_path / "run.mcap").is_file() and out["record"].endswith("run.mcap")


@pytest.mark.slow
def test_a_realtime_run_on_the_board_runs_the_vision_and_records_it(capsys, tmp_path):
    argv = ["run", "--realtime", "--scene", "board", "--duration", "3", "--json"]
    assert main([*argv, "--start-method", "fork", "--out", str(tmp_path)]) == 0
    out = json.loads(capsys.readouterr().out)
    v = out["vision"]
    # 3 s at 66.7 ms: about 45 pairs; the ball, released at 0.5 s, is seen as it rolls.
    assert v["camera_pairs"] > 30 and v["ball_positions"] >= 5 and v["ball_releases"] == 1
    assert out["controller"]["state"] == "RUNNING"
    from jtservo.record.reader import RunReader

    with RunReader(tmp_path / "run.mcap") as r:
        topics = set(r.topics())
    # The vision's records reached the run record from their OS processes.
    assert {"/rcs/camera_pair", "/rcs/ball_image", "/rcs/ball_state", "/ball"} <= topics


def test_a_lockstep_run_on_the_board_rolls_balls_and_times_the_vision(capsys, tmp_path):
    argv = ["run", "--scene", "board", "--duration", "2", "--json", "--out", str(tmp_path)]
    assert main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    v = out["vision"]
    # 2 s at 66.7 ms: 30 pairs; one ball, released at 0.5 s, seen each update on its way.
    assert v["camera_pairs"] == 30 and v["ball_releases"] == 1 and v["ball_positions"] >= 10
    assert v["update_period_ms"] == pytest.approx(66.7, abs=0.1)
    # The seed's 103 ms, less up to one 5 ms plant tick: the second exposure lands on
    # the tick after it, which moves the pair's mid-time stamp later.
    assert 100.0 <= v["latency_p50_ms"] <= 103.0 + 1e-6
    assert out["hold_error_max_mm"] < 2.0


def test_a_lockstep_hold_without_a_scene_reports_no_vision(capsys, tmp_path):
    assert main(["run", "--duration", "0.5", "--json", "--out", str(tmp_path)]) == 0
    assert "vision" not in json.loads(capsys.readouterr().out)


def test_move_reports_its_error_at_the_end(capsys, tmp_path):
    argv = ["move", "--offset", "0", "0.05", "0", "--duration", "1", "--json"]
    assert main([*argv, "--out", str(tmp_path)]) == 0
    out = json.loads(capsys.readouterr().out)
    (step,) = out["steps"]
    assert step["type"] == "move" and step["error_at_end_mm"] < 5.0
    names = {f.split("/")[-1] for f in out["figures"]}
    assert {"tracking_move.png", "torques_move.png"} <= names


# -- the main job, small -------------------------------------------------------------------


@pytest.fixture(scope="module")
def quick_demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = main(["demo", "--quick", "--json", "--out", str(out)])
    assert code == 0
    return out, json.loads(buf.getvalue())


@pytest.mark.slow
def test_demo_quick_sets_the_paper_beside_this_run(quick_demo):
    out, s = quick_demo
    rows = {r["quantity"]: r for r in s["comparison"]}
    assert rows["around-the-loop time (ms)"]["this_run"] == 15.0
    assert abs(rows["steady contact force (N)"]["this_run"] - 41.1) < 0.05 * 41.1
    assert rows["around the loop, 1 ms period (ms)"]["this_run"] <= 2.0
    assert "/3" in rows["catch rate (estimate)"]["this_run"]
    assert s["catch"]["requested"] == 3
    assert rows["vision update / latency (ms)"]["this_run"] == "66.7 / 103"
    names = {f.split("/")[-1] for f in s["figures"]}
    for want in (
        "fig3_timing_seed.png",
        "fig5_contact_forces.png",
        "tracking_contact.png",
        "torques_contact.png",
        "catch_paths_catch_estimate_000.png",
        "catch_outcomes.png",
    ):
        assert want in names
    assert list(out.glob("*.mcap")) == [out / "run.mcap"]


@pytest.mark.slow
@pytest.mark.slow
def test_the_demo_record_has_one_clock_for_its_segments(quick_demo):
    """Header stamps on the run's clock: each ROS 2 message stamped at its log time, in
    every segment of the merged record (timing, contact, each catch trial, merged from
    worker files): plots by stamp lay them end to end."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from jtservo.figures.replay import segments
    from jtservo.record.reader import RunReader

    out, _ = quick_demo
    path = out / "run.mcap"
    with RunReader(path) as r:
        segs = segments(r)
    assert len(segs) >= 5  # timing, contact, the three catch trials, ...
    topics = ["/joint_states", "/truth/tool", "/joint_torque_command"]
    seen: dict[str, set[int]] = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, channel, message, ros in reader.iter_decoded_messages(topics=topics):
            stamp = ros.header.stamp.sec * 1_000_000_000 + ros.header.stamp.nanosec
            assert stamp == message.log_time, (channel.topic, stamp, message.log_time)
            k = next(i for i, sv in enumerate(segs) if sv.offset_ns <= stamp <= sv.end_ns)
            seen.setdefault(channel.topic, set()).add(k)
    assert all(len(ks) >= 5 for ks in seen.values()), seen


@pytest.mark.slow
def test_the_demo_record_is_a_ros2_bag_that_rosbags_reads_in_full(quick_demo):
    """rosbags' AnyReader (an independent ROS 2 bag reader) opens the run folder as a
    rosbag2 bag (its metadata.yaml) and the MCAP file alone, and deserialises every
    message; the 3D view's channels are there, the robot description first."""
    from rosbags.highlevel import AnyReader

    out, _ = quick_demo
    counts: dict[str, int] = {}
    for source in (out, out / "run.mcap"):
        seen: dict[str, int] = {}
        first = None
        with AnyReader([source]) as reader:
            for conn, t, raw in reader.messages():
                msg = reader.deserialize(raw, conn.msgtype)
                seen[conn.topic] = seen.get(conn.topic, 0) + 1
                if first is None:
                    first = (conn.topic, t, msg)
        assert first is not None and first[0] == "/robot_description" and first[1] == 0
        assert "<robot" in first[2].data
        counts = counts or seen
        assert seen == counts  # the bag and the file: the same messages
    assert sum(counts.values()) > 40_000
    for topic in ("/tf_static", "/tf", "/scene", "/scene/moving", "/markers"):
        assert counts.get(topic, 0) >= 1, topic
    assert counts["/camera/camera_info"] == 3  # one per catch trial (three in --quick)
    # The keys rosbag2's own metadata reader takes from a version 5 file (rosbag2_storage
    # yaml.hpp), with the counts and span of the record.
    from ruamel.yaml import YAML

    info = YAML(typ="safe").load((out / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 5 and info["storage_identifier"] == "mcap"
    assert info["relative_file_paths"] == ["run.mcap"]
    assert (info["compression_format"], info["compression_mode"]) == ("", "")
    assert info["message_count"] == sum(counts.values())
    assert isinstance(info["duration"]["nanoseconds"], int)
    assert isinstance(info["starting_time"]["nanoseconds_since_epoch"], int)
    (file,) = info["files"]
    assert file["path"] == "run.mcap" and file["message_count"] == info["message_count"]
    by_topic = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    assert {k: v["message_count"] for k, v in by_topic.items() if v["message_count"]} == counts
    for t in by_topic.values():
        meta = t["topic_metadata"]
        assert meta["serialization_format"] == "cdr" and "/msg/" in meta["type"]
        assert "durability:" in meta["offered_qos_profiles"]
    latched = by_topic["/tf_static"]["topic_metadata"]["offered_qos_profiles"]
    assert "durability: 1" in latched  # transient local


@pytest.mark.slow
def test_the_demo_records_frames_compose_to_the_tool(quick_demo):
    """/tf (base -> link1 -> ... -> link7) and /tf_static (link7 -> tool) composed at an
    instant give the tool pose of the arm's joint angles recorded on /truth/joint_states
    at that instant (/truth/tool is the site MuJoCo computed before the step's
    integration, a step behind)."""
    from jtservo.record.reader import RunReader
    from jtservo.robot import k1607
    from jtservo.spatial import quat_to_matrix

    def pose(tr):
        q = tr["transform"]["rotation"]
        p = tr["transform"]["translation"]
        T = np.eye(4)
        T[:3, :3] = quat_to_matrix([q["w"], q["x"], q["y"], q["z"]])
        T[:3, 3] = [p["x"], p["y"], p["z"]]
        return T

    out, _ = quick_demo
    with RunReader(out / "run.mcap") as r:
        statics = {
            tr["child_frame_id"]: tr for _, m in r.messages("/tf_static") for tr in m["transforms"]
        }
        truth = {t: m["position"] for t, m in r.messages("/truth/joint_states")}
        checked = 0
        for t, m in list(r.messages("/tf"))[::50]:
            T = np.eye(4)
            chain = [tr["child_frame_id"] for tr in m["transforms"]]
            assert chain == [f"link{i}" for i in range(1, 8)]
            for tr in m["transforms"]:
                T = T @ pose(tr)
            T = T @ pose(statics["tool"])
            p, R = k1607.nominal().pose(np.asarray(truth[t]))
            assert np.abs(T[:3, 3] - p).max() < 1e-9 and np.abs(T[:3, :3] - R).max() < 1e-9
            checked += 1
    assert checked >= 10


@pytest.mark.slow
def test_the_shipped_foxglove_layout_is_the_generated_one_and_fits_the_record(
    quick_demo, tmp_path, capsys
):
    """The layout file is what scripts/foxglove_layout.py makes with the foxglove-sdk;
    `jtservo layout` writes it; every topic it shows is in a demo record."""
    import re
    import subprocess
    import sys
    from pathlib import Path

    from jtservo.record.reader import RunReader

    root = Path(__file__).resolve().parents[1]
    done = subprocess.run(
        [sys.executable, str(root / "scripts/foxglove_layout.py"), "--check"],
        capture_output=True,
        text=True,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert main(["layout", "--out", str(tmp_path / "layout.json")]) == 0
    text = (tmp_path / "layout.json").read_text()
    assert json.loads(text)["content"]["type"] == "split"
    shown = set(re.findall(r'"(/[a-z_/]+)', text))
    assert {"/robot_description", "/scene", "/camera/image_a", "/ft_sensor"} <= shown
    out, _ = quick_demo
    with RunReader(out / "run.mcap") as r:
        assert shown <= set(r.topics()), shown - set(r.topics())


@pytest.mark.slow
def test_the_ros2_package_defines_every_record_type_of_a_record(quick_demo, tmp_path):
    """`jtservo ros2-msgs` writes jtservo_msgs: a .msg per record type, the very text the
    demo's record carries for each /rcs channel, with rosidl's names (lowercase fields,
    CamelCase types), parsed by rosbags' ROS 2 grammar; package.xml and CMakeLists.txt
    name them all."""
    import re
    import xml.etree.ElementTree as ET

    from rosbags.typesys import get_types_from_msg

    from jtservo.record.reader import RunReader

    assert main(["ros2-msgs", "--out", str(tmp_path)]) == 0
    pkg = tmp_path / "jtservo_msgs"
    msgs = {p.stem: p.read_text() for p in (pkg / "msg").glob("*.msg")}
    field = re.compile(r"^(?!.*__)(?!.*_$)[a-z][a-z0-9_]*$")
    for name, text in msgs.items():
        assert re.fullmatch(r"[A-Z][A-Za-z0-9]*", name), name
        (fields,) = [f for _, f in get_types_from_msg(text, f"jtservo_msgs/msg/{name}").values()]
        assert all(field.match(f) for f, _ in fields), (name, [f for f, _ in fields])
    cmake = (pkg / "CMakeLists.txt").read_text()
    assert all(f'"msg/{n}.msg"' in cmake for n in msgs)
    assert ET.parse(pkg / "package.xml").getroot().findtext("name") == "jtservo_msgs"
    out, _ = quick_demo
    with RunReader(out / "run.mcap") as r:
        for topic, info in r.topics().items():
            if info.schema_name.startswith("jtservo_msgs/msg/"):
                schema = r.schema(topic)
                assert schema is not None
                assert schema.data.decode() == msgs[info.schema_name.split("/")[-1]], topic


def test_plot_draws_the_same_figures_from_the_record_alone(quick_demo, tmp_path, capsys):
    out, s = quick_demo
    again = tmp_path / "again"
    assert main(["plot", str(out / "run.mcap"), "--out", str(again), "--json"]) == 0
    redrawn = json.loads(capsys.readouterr().out)["figures"]
    assert sorted(f.split("/")[-1] for f in redrawn) == sorted(
        f.split("/")[-1] for f in s["figures"]
    )
    for f in s["figures"]:
        name = f.split("/")[-1]
        a = np.asarray(Image.open(out / name))
        b = np.asarray(Image.open(again / name))
        assert a.shape == b.shape and np.array_equal(a, b), name


def test_figures_drawn_in_worker_processes_are_the_ones_drawn_here(
    quick_demo, tmp_path, monkeypatch
):
    from jtservo.figures import replay

    out, _ = quick_demo
    here = replay.plot_record(out / "run.mcap", tmp_path / "here", workers=1)
    monkeypatch.setattr(replay, "PARALLEL_FROM", 1)  # the quick demo has fewer jobs
    seen: list[tuple[int, int]] = []
    there = replay.plot_record(
        out / "run.mcap", tmp_path / "there", workers=2, progress=lambda k, n: seen.append((k, n))
    )
    assert [f.name for f in there] == [f.name for f in here] and here
    for a, b in zip(here, there, strict=True):
        assert a.read_bytes() == b.read_bytes(), a.name
    assert seen[-1][0] == seen[-1][1] and [k for k, _ in seen] == sorted(k for k, _ in seen)


def test_figures_are_drawn_here_when_the_worker_processes_break(quick_demo, tmp_path, monkeypatch):
    from concurrent.futures.process import BrokenProcessPool

    from jtservo.figures import replay

    out, _ = quick_demo
    here = replay.plot_record(out / "run.mcap", tmp_path / "here", workers=1)

    def broken(*args, **kwargs):
        raise BrokenProcessPool("a worker died")
        yield  # (a generator, as the real one)

    monkeypatch.setattr(replay, "PARALLEL_FROM", 1)
    monkeypatch.setattr(replay, "_drawn_elsewhere", broken)
    again = replay.plot_record(out / "run.mcap", tmp_path / "again", workers=2)
    assert [f.name for f in again] == [f.name for f in here]


# -- the review's cases: runs without a motion, records kept, exit codes ---------------------


def test_a_task_of_dwells_only_succeeds_with_nothing_to_draw(capsys, tmp_path):
    # Nothing commands the servo, so the arm stays on its brakes: no torque, no x_d.
    task = tmp_path / "dwell.toml"
    task.write_text('[[step]]\ntype = "dwell"\nduration_s = 0.2\n')
    assert main(["run", str(task), "--json", "--out", str(tmp_path)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["figures"] == [] and (tmp_path / "run.mcap").is_file()


def test_bad_input_keeps_the_folders_earlier_record(capsys, tmp_path):
    assert (
        main(["move", "--offset", "0", "0.05", "0", "--duration", "1", "--out", str(tmp_path)]) == 0
    )
    before = (tmp_path / "run.mcap").read_bytes()
    capsys.readouterr()
    code = main(["move", "--offset", "0", "0", "-0.05", "--gains", "glass", "--out", str(tmp_path)])
    assert code == EXIT_BAD_INPUT
    _one_line_error(capsys, "--gains", "glass")
    assert (tmp_path / "run.mcap").read_bytes() == before
    assert not list(tmp_path.glob("*.partial"))


def test_options_are_named_in_errors_as_typed(capsys):
    assert main(["move", "--offset", "0", "0", "0.1", "--duration", "nan"]) == EXIT_BAD_INPUT
    _one_line_error(capsys, "--duration")
    assert main(["catch", "--vision-period-ms", "-5"]) == EXIT_BAD_INPUT
    _one_line_error(capsys, "--vision-period-ms")
    assert main(["contact", "--seed", "-1"]) == EXIT_BAD_INPUT
    _one_line_error(capsys, "--seed")


@pytest.mark.slow
def test_teach_writes_the_pose_file_and_records_float_mode(capsys, tmp_path):
    assert main(["teach", "--json", "--out", str(tmp_path)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert (tmp_path / "board_pose.toml").is_file()
    assert out["origin_error_mm"] < 1.0
    names = {f.split("/")[-1] for f in out["figures"]}
    assert names == {"torques_teach.png"}  # float mode: no x_d to track


def test_a_new_run_replaces_the_figures_an_earlier_one_drew(capsys, tmp_path):
    mine = tmp_path / "my_notes.png"
    mine.write_bytes(b"not jtservo's")
    assert (
        main(["move", "--offset", "0", "0.05", "0", "--duration", "1", "--out", str(tmp_path)]) == 0
    )
    assert (tmp_path / "tracking_move.png").is_file()
    task = tmp_path / "dwell.toml"
    task.write_text('[[step]]\ntype = "dwell"\nduration_s = 0.2\n')
    assert main(["run", str(task), "--out", str(tmp_path)]) == 0
    capsys.readouterr()
    assert not (tmp_path / "tracking_move.png").exists()  # the earlier run's, gone
    assert mine.read_bytes() == b"not jtservo's"  # never a file jtservo did not draw


# -- packaging --------------------------------------------------------------------------


def test_version_and_python_dash_m(capsys):
    import subprocess
    import sys

    from jtservo import __version__

    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"jtservo {__version__}"
    done = subprocess.run(
        [sys.executable, "-m", "jtservo", "--version"], capture_output=True, text=True
    )
    assert (done.returncode, done.stdout.strip()) == (0, f"jtservo {__version__}")


def test_shell_completion_completes_commands_and_options():
    import os
    import subprocess
    import sys

    def complete(words: str) -> list[str]:
        env = os.environ | {
            "_JTSERVO_COMPLETE": "complete_bash",
            "COMP_WORDS": words,
            "COMP_CWORD": str(len(words.split()) - 1),
        }
        code = "import sys; from jtservo.cli import main; sys.exit(main())"
        done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
        return done.stdout.split()

    assert complete("jtservo ti") == ["timing"]
    assert "--strategy" in complete("jtservo catch --st")


def test_the_packaged_examples_are_the_ones_in_configs_and_load_by_name():
    from pathlib import Path

    from jtservo.primitive.task import EXAMPLES, Task
    from jtservo.sensory.settings import VisionSettings
    from jtservo.settings import example_file, example_names

    root = Path(__file__).resolve().parents[1]
    for examples, folder in ((EXAMPLES, "tasks"), (VisionSettings.examples, "vision")):
        assert examples is not None
        names = example_names(examples)
        assert names == sorted(p.stem for p in (root / "configs" / folder).glob("*.toml"))
        for name in names:
            packaged = example_file(name, examples)
            assert packaged is not None
            assert packaged.read_text() == (root / "configs" / folder / f"{name}.toml").read_text()
    assert Task.load("free_space").name == Task.load(root / "configs/tasks/free_space.toml").name
    fast = VisionSettings.load("fast_camera")
    assert (fast.update_period_s, fast.latency_s) == (0.0167, 0.0326)
