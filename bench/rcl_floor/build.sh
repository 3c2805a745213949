#!/usr/bin/env bash
# Build the bench's C programs against the ROS wheels in the venv (usage: build.sh VENV OUTDIR):
# echo.c (a C node on rcl, the floor of a compiled estimator; OUTDIR/run.sh runs it) and
# receiver.c (latency.py's C receiver; OUTDIR/receiver.sh). The wheels keep their bundled
# libraries in site-packages/ros_*.libs, and some typesupport libraries reference libpython:
# the wrapper scripts set LD_LIBRARY_PATH for them.
set -euo pipefail
venv=$(cd "$1" && pwd)
out=$2
mkdir -p "$out"
includes=()
for d in "$venv"/include/*/; do includes+=("-I$d"); done
library_path=$venv/lib
for d in "$venv"/lib/python3.*/site-packages/ros_*.libs; do library_path+=":$d"; done
python=$venv/bin/python
read -r -a pylib <<< "$("$python" -c 'import sysconfig; d = sysconfig.get_config_var("LIBDIR"); print("-L" + d, "-Wl,-rpath," + d)')"
for program in echo receiver; do
    cc -O2 "$(dirname "$0")/$program.c" -o "$out/$program" "${includes[@]}" -L"$venv/lib" \
        -lrcl -lrcutils -lrmw -lrosidl_runtime_c \
        -lsensor_msgs__rosidl_typesupport_c -lsensor_msgs__rosidl_generator_c \
        -lbhm_msgs__rosidl_typesupport_c -lbhm_msgs__rosidl_generator_c \
        -Wl,-rpath,"$venv/lib" -Wl,--allow-shlib-undefined "${pylib[@]}" \
        -Wl,--no-as-needed -lpython3.11 2> "$out/$program.log" || { cat "$out/$program.log"; exit 1; }
done
printf '#!/bin/bash\nexport LD_LIBRARY_PATH=%s\nexec %s "$@"\n' "$library_path" "$out/echo" > "$out/run.sh"
printf '#!/bin/bash\nexport LD_LIBRARY_PATH=%s\nexec %s "$@"\n' "$library_path" "$out/receiver" \
    > "$out/receiver.sh"
chmod +x "$out/run.sh" "$out/receiver.sh"
echo "built $out/echo and $out/receiver (run them through $out/run.sh and $out/receiver.sh)"
