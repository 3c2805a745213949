# rosdep keys of bhm_nodes' Python dependencies that rosdep's own rules (ros/rosdistro,
# rosdep/python.yaml) do not have: PyPI packages, installed with pip. Register once, then update:
#   echo "yaml file://$PWD/src/bhm_nodes/rosdep/bhm_nodes.yaml" \
#     | sudo tee /etc/ros/rosdep/sources.list.d/50-bhm_nodes.list && rosdep update
# Versions: requirements/lock.txt (the ones tested).
python3-foxglove-sdk-pip:
  debian:
    pip:
      packages: [foxglove-sdk]
  fedora:
    pip:
      packages: [foxglove-sdk]
  ubuntu:
    pip:
      packages: [foxglove-sdk]
python3-mcap-pip:
  debian:
    pip:
      packages: [mcap]
  fedora:
    pip:
      packages: [mcap]
  ubuntu:
    pip:
      packages: [mcap]
python3-numba-pip:
  debian:
    pip:
      packages: [numba]
  fedora:
    pip:
      packages: [numba]
  ubuntu:
    pip:
      packages: [numba]
python3-pymavlink-pip:
  debian:
    pip:
      packages: [pymavlink]
  fedora:
    pip:
      packages: [pymavlink]
  ubuntu:
    pip:
      packages: [pymavlink]
python3-pyulog-pip:
  debian:
    pip:
      packages: [pyulog]
  fedora:
    pip:
      packages: [pyulog]
  ubuntu:
    pip:
      packages: [pyulog]
python3-rosbags-pip:
  debian:
    pip:
      packages: [rosbags]
  fedora:
    pip:
      packages: [rosbags]
  ubuntu:
    pip:
      packages: [rosbags]
