#!/bin/sh
# Ranked grasps for a 16-bit depth PNG (millimetres) from a vgiga server, with nothing but
# curl and POSIX tools. DIR holds depth.png, intrinsics.json, camera_pose.json and
# workspace.json, as client/examples/depth/ does (docs/api.md, "Detect from depth"):
#   SERVER=http://localhost:8000 client/examples/curl_depth.sh client/examples/depth
# The grasps come back in the frame of camera_pose.json and workspace.json.
DIR=${1:?usage: curl_depth.sh DIR (depth.png, intrinsics.json, camera_pose.json, workspace.json)}
W=$(sed -n 's/.*"width": *\([0-9]*\).*/\1/p' "$DIR/intrinsics.json")
H=$(sed -n 's/.*"height": *\([0-9]*\).*/\1/p' "$DIR/intrinsics.json")
{
  printf '{"views": [{"depth": {"shape": [%s, %s], "dtype": "uint16", "encoding": "png", "data": "' "$H" "$W"
  base64 < "$DIR/depth.png" | tr -d '\n'
  printf '"}, "depth_scale": 0.001, "intrinsics": '
  cat "$DIR/intrinsics.json"
  printf ', "camera_pose": '
  cat "$DIR/camera_pose.json"
  printf '}], "workspace": '
  cat "$DIR/workspace.json"
  printf ', "frame": "%s", "max_grasps": %s}' "${FRAME:-base}" "${MAX_GRASPS:-5}"
} | curl -sS --fail-with-body -H 'Content-Type: application/json' --data-binary @- "${SERVER:-http://localhost:8000}/detect"
