#!/usr/bin/env bash
# Refresh the vendored robosuite meshes of the household object sets
# (sim_harness/vgiga_sim/assets/household/robosuite/; docs/objects.md, "Sources").
#
# Only six small meshes (~200 kB) of robosuite are used, so they are committed with
# robosuite's MIT licence instead of depending on robosuite, whose install brings MuJoCo,
# numba, OpenCV and ~1 GB in all. This script takes them from the wheel of the pinned
# version, without installing it or its dependencies:
#   scripts/refresh_household_meshes.sh [VERSION]     (default: the vendored VERSION)
# After a version change, rebuild docs/objects/household.manifest.json's hashes
# (the household tests compare the files with it).
set -euo pipefail
cd "$(dirname "$0")/.."
dest=sim_harness/vgiga_sim/assets/household/robosuite
version=${1:-$(cat "$dest/VERSION")}
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
python3 -m pip download --no-deps --only-binary=:all: -d "$tmp" "robosuite==$version" >/dev/null
wheel=$(ls "$tmp"/robosuite-*.whl)
meshes=robosuite/models/assets/objects/meshes
names=(bottle milk cereal can bread lemon)
python3 -m zipfile -e "$wheel" "$tmp/x" >/dev/null
for n in "${names[@]}"; do
  cp "$tmp/x/$meshes/$n.obj" "$tmp/x/$meshes/$n.mtl" "$dest/"
done
cp "$tmp/x/robosuite-$version.dist-info/licenses/LICENSE" "$dest/LICENSE"
echo "$version" > "$dest/VERSION"
echo "refreshed $dest from robosuite $version"
