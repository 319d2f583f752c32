#!/usr/bin/env bash
# The wheels the GPU machine lacks (mujoco, mujoco-mjx, pydantic, flatbuffers and their dependencies, ~34 MB)
# into .whl/ (ignored by git), for the device tool's carry=[".whl"]; a new checkout has none. ~5 s.
#   bash bench/fetch_wheels.sh
set -euo pipefail
cd "$(dirname "$0")/.."
mkdir -p .whl
python3 -m pip download -q -d .whl --no-deps --python-version 3.12 --only-binary=:all: \
    --platform manylinux_2_28_x86_64 --platform manylinux2014_x86_64 --platform manylinux_2_17_x86_64 \
    mujoco==4.1.0 mujoco-core==4.1.0 mujoco-studio==4.1.0 mujoco-studio-wasm==4.1.0 mujoco-mjx==4.1.0 glfw \
    pyopengl trimesh websockets pydantic pydantic-core annotated-types typing-inspection \
    "typing-extensions>=4.16" flatbuffers 2>&1 | grep -v "^WARNING: Location" || true
ls .whl
