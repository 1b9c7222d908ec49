# rosdep keys package.xml uses that rosdistro's base.yaml / python.yaml do not define
# (checked against rosdistro, 2026-08). Add this file to rosdep's sources once:
#   echo "yaml file://$PWD/rosdep.yaml" | sudo tee /etc/ros/rosdep/sources.list.d/50-leader-follower-cell.list
#   rosdep update && rosdep install --from-paths . --ignore-src -y
python3-pybind11:
  debian: [python3-pybind11]
  ubuntu: [python3-pybind11]
  fedora: [python3-pybind11]
  osx:
    pip:
      packages: [pybind11]
python3-zstandard:
  debian: [python3-zstandard]
  ubuntu: [python3-zstandard]
  fedora: [python3-zstandard]
  osx:
    pip:
      packages: [zstandard]
python3-mcap:
  debian:
    pip:
      packages: [mcap]
  ubuntu:
    pip:
      packages: [mcap]
  fedora:
    pip:
      packages: [mcap]
  osx:
    pip:
      packages: [mcap]
