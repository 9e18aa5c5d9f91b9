# rosdep keys halfcar needs that rosdistro (rosdep/python.yaml) does not define: installed with
# pip, as rosdep's pip installer does for the *-pip keys it has (python3-rosbags-pip, ...).
# Register once (docs/ros.md):
#   echo "yaml file://$PWD/rosdep/halfcar.yaml" | sudo tee /etc/ros/rosdep/sources.list.d/50-halfcar.list
#   rosdep update
python3-pydoe3-pip:
  debian:
    pip:
      packages: [pyDOE3]
  ubuntu:
    pip:
      packages: [pyDOE3]
python3-statsmodels-pip:
  debian:
    pip:
      packages: [statsmodels]
  ubuntu:
    pip:
      packages: [statsmodels]
python3-threadpoolctl-pip:
  debian:
    pip:
      packages: [threadpoolctl]
  ubuntu:
    pip:
      packages: [threadpoolctl]
python3-numba-pip:
  debian:
    pip:
      packages: [numba]
  ubuntu:
    pip:
      packages: [numba]
python3-distributed-pip:
  debian:
    pip:
      packages: [distributed]
  ubuntu:
    pip:
      packages: [distributed]
python3-pyarrow-pip:
  debian:
    pip:
      packages: [pyarrow]
  ubuntu:
    pip:
      packages: [pyarrow]
python3-mcap-pip:
  debian:
    pip:
      packages: [mcap]
  ubuntu:
    pip:
      packages: [mcap]
