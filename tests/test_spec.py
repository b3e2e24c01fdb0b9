"""The K-1607 data file and its loader, against the numbers of ../shared/spec/k1607.md."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from jtservo.robot import ArmDataError, k1607, load
from jtservo.robot.model import ArmModel

PACKAGED_TOML = Path(__file__).resolve().parents[1] / "src/jtservo/robot/data/k1607.toml"

# ../shared/spec/k1607.md, "One check value": the gravity-compensation torque at q = 0
# with g = (0, 0, -9.80665) in the base frame, N·m, to be reproduced within 1e-3 N·m.
SPEC_GRAVITY_AT_ZERO = np.array([0.0, -111.7655, 0.0, 25.1085, 0.0, 2.8293, 0.0])
# ../shared/spec/k1607.md, "How the modules make the seven links": moving mass, kg.
SPEC_MOVING_MASS_KG = 125.645
# ../shared/spec/k1607.md, "Kinematics": tool plate at q = 0, m (4 decimals given).
SPEC_TOOL_PLATE_AT_ZERO = np.array([-0.1429, 0.0, 1.5442])


@pytest.fixture(scope="module")
def packaged_text() -> str:
    return PACKAGED_TOML.read_text()


def _write(tmp_path: Path, text: str, name: str = "arm.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def _edit(text: str, pattern: str, replacement: str) -> str:
    """Replaces exactly one line-anchored match, so an edit can never silently miss."""
    new, n = re.subn(pattern, replacement, text, count=1, flags=re.MULTILINE)
    assert n == 1, f"pattern {pattern!r} not found in the packaged file"
    return new


# -- the spec's check values ---------------------------------------------------------------


def test_gravity_at_zero_matches_spec_check_value() -> None:
    tau = k1607.nominal().gravity(np.zeros(7))
    np.testing.assert_allclose(tau, SPEC_GRAVITY_AT_ZERO, rtol=0.0, atol=1e-3)


def test_moving_mass_matches_spec() -> None:
    s = k1607.spec()
    assert s.moving_mass == pytest.approx(SPEC_MOVING_MASS_KG, abs=1e-3)
    # The seven links carry every module's mass: the gripper is not part of it.
    assert len(s.links) == 7
    assert all(link.mass > 0.0 for link in s.links)


def test_tool_plate_at_zero_matches_spec() -> None:
    s = k1607.spec()
    p, quat = k1607.nominal().fk(np.zeros(7))
    # At q = 0 frame 7 is aligned with the base, so z7 is world +Z.
    np.testing.assert_allclose(np.abs(quat), [1.0, 0.0, 0.0, 0.0], atol=1e-12)
    tool_plate = p - np.array([0.0, 0.0, s.gripper.length])
    np.testing.assert_allclose(tool_plate, SPEC_TOOL_PLATE_AT_ZERO, rtol=0.0, atol=1e-4)
    assert s.tool_plate == pytest.approx(6.6 * 0.0254 + 0.005, abs=1e-12)  # 0.17264 m


def test_gravity_with_gripper_adds_only_on_loaded_joints() -> None:
    # At q = 0 the arm is vertical: the gripper (on the z7 axis) adds torque at no joint
    # except through the x offsets of the pitch axes, so joints 1, 3, 5, 7 stay at zero.
    bare = k1607.nominal().gravity(np.zeros(7))
    loaded = k1607.nominal(with_gripper=True).gravity(np.zeros(7))
    np.testing.assert_allclose(loaded[[0, 2, 4, 6]], 0.0, atol=1e-9)
    assert not np.allclose(bare, loaded)


# -- the loader's errors -------------------------------------------------------------------


def test_packaged_file_copy_loads_like_the_packaged_data(
    tmp_path: Path, packaged_text: str
) -> None:
    # Baseline for the malformed-file tests: the unedited text loads, so each error below
    # comes from its edit alone.
    s = load(_write(tmp_path, packaged_text))
    ref = k1607.spec()
    assert s.moving_mass == pytest.approx(ref.moving_mass, abs=1e-12)
    np.testing.assert_array_equal(s.a, ref.a)
    np.testing.assert_array_equal(s.ready_q, ref.ready_q)


def test_missing_file_raises(tmp_path: Path) -> None:
    with pytest.raises(ArmDataError, match=r"arm data file.*cannot read"):
        load(tmp_path / "does_not_exist.toml")


def test_invalid_toml_raises(tmp_path: Path, packaged_text: str) -> None:
    broken = _edit(packaged_text, r"^gravity_m_s2 = .*$", "gravity_m_s2 = = 9.8 [")
    with pytest.raises(ArmDataError, match="not valid TOML"):
        load(_write(tmp_path, broken))


@pytest.mark.parametrize(
    ("pattern", "field"),
    [
        (r"^gravity_m_s2 = .*$", "gravity_m_s2"),
        (r"^d_in = .*$", "d_in"),
        (r"^ready_q_rad = .*$", "ready_q_rad"),
        (r"^stribeck_velocity_rad_s = .*$", "stribeck_velocity_rad_s"),
        (r"^length_m = .*$", "length_m"),
        (r"^offset_in = .*$", "offset_in"),
    ],
)
def test_missing_field_raises_naming_it(
    tmp_path: Path, packaged_text: str, pattern: str, field: str
) -> None:
    broken = _edit(packaged_text, pattern, "")
    with pytest.raises(ArmDataError) as info:
        load(_write(tmp_path, broken))
    assert field in str(info.value)


@pytest.mark.parametrize(
    ("pattern", "replacement", "field"),
    [
        (r"^ready_q_rad = .*$", "ready_q_rad = [0.0, -0.5, 0.0, -0.9, 0.0, -1.7]", "ready_q_rad"),
        (r"^a_in = .*$", "a_in = [0.0, 0.0, -5.625, -4.250, 4.250, -3.125, 3.125, 1.0]", "a_in"),
        (r"^cg_in = \[0\.0, -1\.90, -1\.00\]$", "cg_in = [0.0, -1.90]", "cg_in"),
        (r"^torque_limit_Nm = .*$", "torque_limit_Nm = []", "torque_limit_Nm"),
    ],
)
def test_wrong_length_list_raises_naming_it(
    tmp_path: Path, packaged_text: str, pattern: str, replacement: str, field: str
) -> None:
    broken = _edit(packaged_text, pattern, replacement)
    with pytest.raises(ArmDataError, match=r"\(allowed: [37] numbers") as info:
        load(_write(tmp_path, broken))
    assert field in str(info.value)


def test_non_numeric_list_raises_naming_it(tmp_path: Path, packaged_text: str) -> None:
    broken = _edit(packaged_text, r"^d_in = .*$", 'd_in = ["a", 0, 27, 0, 27, 0, 0]')
    with pytest.raises(ArmDataError, match="d_in"):
        load(_write(tmp_path, broken))


def test_inconsistent_limits_raise(tmp_path: Path, packaged_text: str) -> None:
    # Stiction below Coulomb friction at joint 1 only (breakaway < sliding: unphysical).
    stiction = k1607.spec().drive.stiction.copy()
    stiction[0] = 0.5 * k1607.spec().drive.coulomb[0]
    listed = ", ".join(repr(float(v)) for v in stiction)
    broken = _edit(packaged_text, r"^stiction_Nm = .*$", f"stiction_Nm = [{listed}]")
    with pytest.raises(ArmDataError, match="stiction_Nm"):
        load(_write(tmp_path, broken))
    # And one lower joint limit above its upper one.
    broken = _edit(
        packaged_text, r"^lower_deg = .*$", "lower_deg = [-170, -120, -170, 130, -170, -120, -170]"
    )
    with pytest.raises(ArmDataError, match="lower_deg"):
        load(_write(tmp_path, broken))


def test_unknown_inertia_completion_raises(tmp_path: Path, packaged_text: str) -> None:
    broken = _edit(packaged_text, r"^inertia_completion = .*$", 'inertia_completion = "magic"')
    with pytest.raises(ArmDataError, match="inertia_completion"):
        load(_write(tmp_path, broken))


def test_missing_module_mass_raises(tmp_path: Path, packaged_text: str) -> None:
    broken = _edit(packaged_text, r"^mass_lb = 53\.0$", "")
    with pytest.raises(ArmDataError, match="mass_lb"):
        load(_write(tmp_path, broken))


# -- perturbed plants ----------------------------------------------------------------------


def _masses(spec) -> np.ndarray:
    return np.array([link.mass for link in spec.links])


def test_perturbed_is_reproducible_and_differs_from_nominal() -> None:
    nominal = k1607.spec()
    a = nominal.perturbed(seed=7)
    b = nominal.perturbed(seed=7)
    c = nominal.perturbed(seed=8)
    np.testing.assert_array_equal(_masses(a), _masses(b))
    for la, lb in zip(a.links, b.links, strict=True):
        np.testing.assert_array_equal(la.com, lb.com)
    assert not np.allclose(_masses(a), _masses(nominal), rtol=1e-6, atol=0.0)
    assert not np.allclose(_masses(a), _masses(c), rtol=1e-6, atol=0.0)
    # Kinematics are untouched: only mass properties are perturbed.
    np.testing.assert_array_equal(a.a, nominal.a)
    np.testing.assert_array_equal(a.d, nominal.d)
    # The nominal spec itself is not modified.
    assert nominal.moving_mass == pytest.approx(SPEC_MOVING_MASS_KG, abs=1e-3)


@pytest.mark.parametrize(("fraction", "offset"), [(0.05, 0.005), (0.2, 0.02), (0.0, 0.0)])
def test_perturbed_stays_within_bounds(fraction: float, offset: float) -> None:
    nominal = k1607.spec()
    for seed in range(20):
        p = nominal.perturbed(seed=seed, mass_fraction=fraction, com_offset=offset)
        ratio = _masses(p) / _masses(nominal)
        assert np.all(np.abs(ratio - 1.0) <= fraction + 1e-12)
        for lp, ln in zip(p.links, nominal.links, strict=True):
            assert np.all(np.abs(lp.com - ln.com) <= offset + 1e-12)
            np.testing.assert_allclose(lp.inertia, ln.inertia * (lp.mass / ln.mass), rtol=1e-12)


@pytest.mark.parametrize(
    ("fraction", "offset"),
    [(-0.01, 0.005), (1.0, 0.005), (np.nan, 0.005), (0.05, -1e-3), (0.05, 0.1)],
)
def test_perturbed_rejects_bad_parameters(fraction: float, offset: float) -> None:
    with pytest.raises(ArmDataError, match="mass_fraction"):
        k1607.spec().perturbed(seed=0, mass_fraction=fraction, com_offset=offset)


def test_perturbed_plant_model_has_different_gravity() -> None:
    q = k1607.spec().ready_q
    nominal = k1607.nominal().gravity(q)
    perturbed = ArmModel(k1607.spec().perturbed(seed=1)).gravity(q)
    assert np.abs(perturbed - nominal).max() > 0.1


# -- link inertias -------------------------------------------------------------------------


def test_link_inertias_are_physical() -> None:
    for i, link in enumerate(k1607.spec().links):
        inertia = link.inertia
        assert inertia.shape == (3, 3)
        np.testing.assert_allclose(
            inertia, inertia.T, rtol=0.0, atol=1e-15, err_msg=f"link {i + 1}"
        )
        w = np.linalg.eigvalsh(inertia)
        assert w.min() > 0.0, f"link {i + 1}: eigenvalues {w}"
        # Triangle inequality of principal moments, A + B >= C (every permutation).
        assert w[0] + w[1] >= w[2], f"link {i + 1}: {w}"
        # The diagonal (moments about the link axes) obeys it too, as MuJoCo requires.
        d = np.diag(inertia)
        for k in range(3):
            assert d[k] <= d[(k + 1) % 3] + d[(k + 2) % 3] + 1e-12, f"link {i + 1}: {d}"


def test_inertia_completion_is_needed_and_leaves_gravity(
    tmp_path: Path, packaged_text: str
) -> None:
    raw = load(
        _write(
            tmp_path,
            _edit(packaged_text, r"^inertia_completion = .*$", 'inertia_completion = "none"'),
        )
    )
    violates = []
    for link in raw.links:
        w = np.linalg.eigvalsh(link.inertia)
        violates.append(w[0] + w[1] < w[2] - 1e-12)
    # The spec's bare numbers break the triangle inequality (at least link 1: the J2 clevis
    # with J1's axial inertia folded in) -- the reason the completion exists.
    assert violates[0]
    # Completion changes only the inertias: masses and CGs, hence gravity, are the same.
    done = k1607.spec()
    np.testing.assert_array_equal(_masses(raw), _masses(done))
    rng = np.random.default_rng(3)
    for _ in range(3):
        q = rng.uniform(done.limits.lower, done.limits.upper)
        np.testing.assert_allclose(
            ArmModel(raw).gravity(q), ArmModel(done).gravity(q), rtol=0.0, atol=1e-10
        )
    # ... and only by the minimal amount: the largest principal moment is unchanged.
    for lr, ld in zip(raw.links, done.links, strict=True):
        assert np.linalg.eigvalsh(ld.inertia)[2] == pytest.approx(
            np.linalg.eigvalsh(lr.inertia)[2], rel=1e-9
        )
