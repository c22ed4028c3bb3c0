# Validation rig of paper §IV.A, 8 bar: two DMSP-10 pairs (shoulder and elbow).
# ROS params format. The `plant` section configures the simulated rig
# (spanmorph_ros.core.plant, docs/plant.md); keys left out take the PlantParams defaults.
# SI units: Pa (gauge unless stated), m, m^2, rad, s, V.
/**:
  ros__parameters:
    plant:
      supply_pressure: 8.0e+5        # 8 bar gauge: the DMSP-10 limit
      shoulder:
        pam_type: dmsp10
        # The built joint (docs/plant.md, "Calibration to the paper"): the designed 53.5 mm crank, both
        # muscles mounted 4.5 mm pre-stretched at 59.4 deg (the coupled IK's angle at 50 % span).
        # The values are the plant's defaults, stated here as the rig's measurements.
        radius: 0.0535
        mounted_lengths: [0.3045, 0.3045]
        neutral_offset: 0.2513             # [rad] from mid-range (45 deg): the mounting angle 59.4 deg
        valve:
          exhaust_cda: 3.7e-7                    # calibrated vent-side restriction (docs/plant.md)
        line: {cda_a: 5.0e-7, cda_b: 5.0e-7}     # calibrated series restriction (docs/plant.md)
      elbow:
        pam_type: dmsp10
        # A 37.2 mm crank, muscles mounted taut (at L0) at 120.3 deg (50 % span)
        radius: 0.0372
        mounted_lengths: [0.300, 0.300]
        neutral_offset: 0.0925             # [rad] from mid-range (115 deg): the mounting angle 120.3 deg
        valve:
          exhaust_cda: 3.7e-7
        line: {cda_a: 5.0e-7, cda_b: 5.0e-7}
      sensors:
        pot:                          # the simulated hardware's calibration; potentiometer_publisher
          shoulder: {offset_counts: 100.0}   # reads it back with the same numbers (keeps 0 rad off the ADC rail)
      supply_ripple: {std: 0.017, tau: 10.0}    # regulator droop: 1.7 % (0.1 bar at 6 bar) over 10 s (Fig 7)
      solver: {method: rosenbrock2, step: 0.001}
    # Rig-wide sections read by several nodes (core.kinematics, core.mapping, core.dac); SI units, rad.
    # The valve DAC of the board, the one place it is set: joint_pid quantises with it, the
    # valve_driver checks and applies those codes (serial board, simulated plant, mcu-emulator).
    # The paper limited the DAC span to <= 4 V. valve_centre: the valve command of the spool
    # centre [V], the PIDs' centre and the fail-safe centre (sent as its code).
    dac: {bits: 8, u_lo: 3.0, u_hi: 7.0, valve_centre: 5.0}
    geometry:
      a1: 0.240                        # Table 1 link lengths [m]
      a2: 0.270
      a3: 0.190
      ik_mode: coupled_xy              # the rig's passive wrist is linked to the elbow
    span_map:
      x_max: 0.700                     # [A] straight-wing reach [m]
      y_max: 0.160                     # [A] a1 - a2 + a3 [m]
      domain_lo: 25.0                  # operating domain [% of max span]
      domain_hi: 75.0
      out_of_domain: error             # span_command refuses setpoints outside the domain
    # The semi-span's planform (core/planform.py), for /wing/area/setpoint and /wing/area/measured [A]:
    # a chord strip per member and the skin between them; the paper gives no planform.
    wing_area:
      model: members
      chords: [0.22, 0.22, 0.16]       # [m] humerus, forearm, hand: 0.1426 m^2 straight, aspect ratio 6.9

span_command:
  ros__parameters:
    publish_rate: 50.0                 # /span/command [Hz]
    max_extension_rate: 20.0           # [%/s], illustrative (the paper gives no avian rates)
    max_retraction_rate: 20.0
    profile: {kind: hold, offset: 50.0, amplitude: 20.0, omega: 0.5}

inverse_kinematics:
  ros__parameters:
    unreachable_policy: clamp
    fk_rate: 0.0                       # [Hz] /wing/measured at most this often, by stamps (0: every state)

potentiometer_publisher:
  ros__parameters:
    calibration:
      shoulder: {offset_counts: 100.0} # must match the potentiometer actually fitted (plant.sensors.pot in sim)
    filter: {position_tau: 0.0, velocity_tau: 0.05}
    # Where each joint rests when fully driven (both valves at dac.u_lo, then u_hi) [rad]. The twin's
    # muscles stall short of the Table 1 stops, here (test_end_stops holds these to the plant);
    # `spanmorph calibrate pots` derives the calibration from the counts there. On the rig: measure.
    end_stops:
      shoulder: [0.9233, 1.1501]   # 52.90-65.90 deg
      elbow: [1.8476, 2.3517]      # 105.86-134.74 deg

# PID gains (V/rad, V/(rad s), V s/rad), hand-tuned on the calibrated twin: kp 20 keeps the phase
# lag of the Fig 15 span sine under 5 deg where the joints reach their limits (docs/plant.md).
# `spanmorph tune` writes gains in this same format (README, "Tracking").
joint_pid_shoulder:
  ros__parameters:
    pid: {kp: 20.0, ki: 5.0, kd: 0.0, u_min: 3.0, u_max: 7.0}
    watchdog_timeout: 0.1              # [s] stale feedback or target -> valve centred, ERROR
    watchdog_rate: 100.0               # [Hz] freshness check: trips within 0.1 s + 10 ms

joint_pid_elbow:
  ros__parameters:
    pid: {kp: 20.0, ki: 5.0, kd: 0.0, u_min: 3.0, u_max: 7.0}
    watchdog_timeout: 0.1              # [s] stale feedback or target -> valve centred, ERROR
    watchdog_rate: 100.0               # [Hz] freshness check: trips within 0.1 s + 10 ms

valve_driver:
  ros__parameters:
    sample_rate: 100                   # sensor sample rate [Hz]
    command_timeout: 0.1               # a valve without a fresh command is centred [s]
