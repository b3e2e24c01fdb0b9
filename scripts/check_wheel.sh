#!/bin/sh
# The wheel as a user gets it: built from this checkout, installed into a fresh venv
# (its dependencies from the package index), then run in an empty folder, far from the
# checkout: `jtservo --version`, `python -m jtservo demo --quick`, `jtservo run
# free_space` (a packaged example, by name). Prints each step; exits non-zero on the
# first that fails.
#
#   scripts/check_wheel.sh [WORKDIR]      (default: a new temporary folder)
set -eu
here=$(cd "$(dirname "$0")/.." && pwd)
work=${1:-$(mktemp -d)}
python=${PYTHON:-python3}
mkdir -p "$work/wheel" "$work/empty"
echo "== building the wheel in $work/wheel"
"$python" -m pip wheel --quiet --no-deps -w "$work/wheel" "$here"
echo "== a fresh venv: $work/venv"
"$python" -m venv "$work/venv"
"$work/venv/bin/python" -m pip install --quiet --upgrade pip
"$work/venv/bin/python" -m pip install --quiet "$work"/wheel/jtservo-*.whl
cd "$work/empty"
echo "== jtservo --version"
"$work/venv/bin/jtservo" --version
echo "== python -m jtservo demo --quick"
MUJOCO_GL=${MUJOCO_GL:-egl} "$work/venv/bin/python" -m jtservo demo --quick
echo "== jtservo run free_space"
"$work/venv/bin/jtservo" run free_space
echo "== the wheel's files: LICENSE, py.typed, examples"
"$work/venv/bin/python" - <<'PY'
from importlib import metadata, resources

files = {str(f) for f in metadata.files("jtservo")}
for need in ("jtservo/py.typed", "jtservo/primitive/data/tasks/free_space.toml",
             "jtservo/sensory/data/vision/fast_camera.toml"):
    assert need in files, need
assert any(f.endswith("licenses/LICENSE") for f in files), "LICENSE"
assert resources.files("jtservo.primitive").joinpath("data/tasks/free_space.toml").is_file()
print("ok:", len(files), "files")
PY
echo "== all passed ($work)"
