# Parameters of halfcar_optimizer/optimizer (every one, with its default).
#   ros2 run halfcar_optimizer optimizer --ros-args --params-file optimizer.yaml
# Then: ros2 service call /optimizer/run_doe std_srvs/srv/Trigger (and .../cancel).
# SI units (m, s, rad, Hz). `/**` applies them to the node whatever its name or namespace.
/**:
  ros__parameters:
    factors: [kfs, krs, bf, br]           # vehicle parameters varied by the DOE
    range_pct: 20.0                       # +- range around the base vehicle (%)
    design: full                          # full | ccd | bbd
    levels: 3                             # levels of the full factorial
    centre_points: 0                      # extra centre points
    ccd_kind: face                        # face | rotatable | inscribed | circumscribed
    speeds_kmh: [4.57]                    # scenario speeds (km/h); several make a robust study
    road: bump                            # bump | step | sine | iso8608
    model: quadratic                      # linear | interaction | quadratic
    goals: ["peak_acceleration:minimize", "peak_pitch:minimize"]  # response:goal[:lower:target:upper[:weight[:importance]]]
    aggregate: mean                       # mean | worst desirability over scenarios
    rate: 500.0                           # simulation rate (Hz)
    direct: false                         # also optimise directly on the simulator
    vehicle_yaml: ""                      # calibrated base vehicle YAML (empty: Table 3)
    scheduler: ""                         # Dask scheduler tcp://host:8786 for the simulations (empty: in the node)
