#!/usr/bin/env bash
# Build bench/rcl_floor/echo.c against the ROS wheels in the venv (usage: build.sh VENV OUTDIR).
# The wheels keep their bundled libraries in site-packages/ros_*.libs, and some typesupport
# libraries reference libpython: the wrapper OUTDIR/run.sh sets LD_LIBRARY_PATH for them.
set -euo pipefail
venv=$(cd "$1" && pwd)
out=$2
mkdir -p "$out"
includes=()
for d in "$venv"/include/*/; do includes+=("-I$d"); done
library_path=$venv/lib
for d in "$venv"/lib/python3.*/site-packages/ros_*.libs; do library_path+=":$d"; done
python=$venv/bin/python
# shellcheck disable=SC2046
cc -O2 "$(dirname "$0")/echo.c" -o "$out/echo" "${includes[@]}" -L"$venv/lib" \
    -lrcl -lrcutils -lrmw -lrosidl_runtime_c \
    -lsensor_msgs__rosidl_typesupport_c -lsensor_msgs__rosidl_generator_c \
    -lbhm_msgs__rosidl_typesupport_c -lbhm_msgs__rosidl_generator_c \
    -Wl,-rpath,"$venv/lib" -Wl,--allow-shlib-undefined \
    $("$python" -c 'import sysconfig; print("-L" + sysconfig.get_config_var("LIBDIR"), "-Wl,-rpath," + sysconfig.get_config_var("LIBDIR"))') \
    -Wl,--no-as-needed -lpython3.11 2> "$out/build.log" || { cat "$out/build.log"; exit 1; }
printf '#!/bin/bash\nexport LD_LIBRARY_PATH=%s\nexec %s "$@"\n' "$library_path" "$out/echo" > "$out/run.sh"
chmod +x "$out/run.sh"
echo "built $out/echo (run it through $out/run.sh)"
