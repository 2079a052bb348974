#!/bin/sh
# Ranked grasps for a TSDF .npy file (a (40, 40, 40) float32 grid in the wire encoding,
# see docs/api.md) from a vgiga server, with nothing but curl:
#   SERVER=http://localhost:8000 QUERY='max_grasps=5&seed=0' client/examples/curl.sh tsdf.npy
curl -sS --fail-with-body -H 'Content-Type: application/x-npy' --data-binary @"${1:?usage: curl.sh TSDF.npy}" "${SERVER:-http://localhost:8000}/detect?${QUERY:-max_grasps=5}"
