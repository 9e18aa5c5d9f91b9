<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>halfcar</name>
  <version>0.1.0</version>
  <description>Pure-Python core of halfcar (no rclpy): half-car model, roads, exact solver, IMU synthesis, effects, estimation, DOE and model-vs-measurement analysis; the `halfcar` command.</description>
  <maintainer email="dev@halfcar.invalid">halfcar developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-pandas</exec_depend>
  <exec_depend>python3-statsmodels-pip</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-threadpoolctl-pip</exec_depend>
  <!-- the compiled hot loops (halfcar.sim.compiled); without it the numpy path runs -->
  <exec_depend>python3-numba-pip</exec_depend>
  <!-- pip-only on most distributions (rosdep keys *-pip): -->
  <exec_depend>python3-rosbags-pip</exec_depend>
  <exec_depend>python3-filterpy-pip</exec_depend>
  <exec_depend>python3-pydoe3-pip</exec_depend>
  <exec_depend>python3-markdown</exec_depend>
  <!-- halfcar batch / doe on a Dask cluster (halfcar.common.executor); the batch table is Parquet -->
  <exec_depend>python3-distributed-pip</exec_depend>
  <exec_depend>python3-pyarrow-pip</exec_depend>
  <!-- the MCAP (Foxglove) view of a drive: halfcar.reports.mcapview -->
  <exec_depend>python3-mcap-pip</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
