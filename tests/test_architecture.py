"""The layer rule, enforced: the import contracts of pyproject.toml (function-local
imports counted), and the controller's packages used on a "machine" without MuJoCo."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_the_import_contracts_hold() -> None:
    """Layers point down, the controller never reaches the simulator or MuJoCo, and no
    two modules of a package import each other (import-linter, as `make lint` runs it)."""
    code = (
        "import sys; from importlinter.cli import lint_imports; "
        f"sys.exit(lint_imports(config_filename={str(ROOT / 'pyproject.toml')!r}, "
        "no_cache=True, no_logo=True))"
    )
    r = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT
    )
    assert r.returncode == 0, r.stdout + r.stderr
    assert "0 broken" in r.stdout and "3 kept" in r.stdout, r.stdout


_WITHOUT_MUJOCO = textwrap.dedent(
    """
    import sys

    sys.modules["mujoco"] = None  # `import mujoco` now raises ImportError
    try:
        import mujoco  # noqa: F401
    except ImportError:
        pass
    else:
        raise SystemExit("mujoco was not blocked")

    import importlib
    import pkgutil

    # Every module of the controller's packages, and every name they export (their
    # __init__ loads lazily: importing the package alone would prove nothing).
    for pkg in ("spatial", "robot", "workcell", "rcs", "servo", "primitive", "sensory"):
        package = importlib.import_module(f"jtservo.{pkg}")
        for info in pkgutil.walk_packages(package.__path__, f"{package.__name__}."):
            importlib.import_module(info.name)
        for name in package.__all__:
            getattr(package, name)
    from jtservo.primitive.processes import FACTORIES as PRIMITIVE
    from jtservo.primitive.settings import PrimitiveSettings
    from jtservo.sensory.processes import FACTORIES as VISION
    from jtservo.sensory.settings import VisionSettings
    from jtservo.servo.processes import FACTORIES as SERVO
    from jtservo.servo.settings import ServoSettings

    # Not only importable: each level's processes build themselves (files, models, the
    # compiled kernels) as they would on a vision or planning machine.
    for factories, settings in (
        (VISION, VisionSettings()),
        (PRIMITIVE, PrimitiveSettings(catches=True)),
        (SERVO, ServoSettings()),
    ):
        for cls in factories.values():
            cls(settings).setup()
    loaded = sorted(m for m in sys.modules if m == "jtservo.sim" or m.startswith("jtservo.sim."))
    assert not loaded, loaded
    print("ok")
    """
)


@pytest.mark.slow
def test_the_controller_runs_without_mujoco() -> None:
    """``jtservo.servo``, ``primitive``, ``sensory``, ``rcs`` and ``robot`` import, and
    every one of their processes sets itself up, with MuJoCo unimportable."""
    r = subprocess.run(
        [sys.executable, "-c", _WITHOUT_MUJOCO], capture_output=True, text=True, timeout=300
    )
    assert r.returncode == 0 and r.stdout.strip().endswith("ok"), r.stdout + r.stderr


def _packages_with_stubs() -> list[str]:
    src = ROOT / "src" / "jtservo"
    return sorted(p.parent.name for p in src.glob("*/__init__.pyi"))


@pytest.mark.parametrize("pkg", _packages_with_stubs())
def test_a_packages_stub_and_its_lazy_names_agree(pkg: str) -> None:
    """The type stub a package's __init__ loads from names what the package exports: its
    ``__all__`` is the stub's imports, and each resolves to the object of its module."""
    import ast
    import importlib

    stub = ROOT / "src" / "jtservo" / pkg / "__init__.pyi"
    tree = ast.parse(stub.read_text())
    imported = {a.name for n in tree.body if isinstance(n, ast.ImportFrom) for a in n.names}
    (declared,) = [
        ast.literal_eval(n.value)
        for n in tree.body
        if isinstance(n, ast.Assign) and getattr(n.targets[0], "id", "") == "__all__"
    ]
    assert set(declared) == imported
    package = importlib.import_module(f"jtservo.{pkg}")
    assert set(package.__all__) == imported and set(dir(package)) >= imported
    for n in tree.body:
        if isinstance(n, ast.ImportFrom) and n.module:
            module = importlib.import_module(f"jtservo.{pkg}.{n.module}")
            for a in n.names:
                assert getattr(package, a.name) is getattr(module, a.name)
