"""The topic contract of the graph: every topic name in one place (see README, "Topics").

Per-joint topics are formatted with the joint name ("shoulder", "elbow"); pressure topics with
the muscle name ("shoulder_A", ...). All units SI and radians (REP 103).
"""

__all__ = ["CLOCK", "DIAGNOSTICS", "JOINTS_STATE", "JOINTS_TARGET", "PID_STATE", "PUBLISH_DEPTH",
           "RIG_PRESSURE", "RIG_RAW", "RIG_SUPPLY",
           "SPAN_COMMAND", "SPAN_SETPOINT", "VALVE_COMMAND", "WING_AREA_MEASURED", "WING_AREA_SETPOINT",
           "WING_AREA_SETPOINT_PCT", "WING_MEASURED", "WING_TARGET"]

SPAN_SETPOINT = "/span/setpoint"  # std_msgs/Float64, % of max span, from users / CLI
SPAN_COMMAND = "/span/command"  # spanmorph_msgs/SpanCommand, % of max span, rate-limited, fixed rate
WING_TARGET = "/wing/target"  # spanmorph_msgs/WingTarget, tip target from eqs 18-19
WING_MEASURED = "/wing/measured"  # spanmorph_msgs/WingTarget, FK of the measured joint angles
WING_AREA_SETPOINT = "/wing/area/setpoint"  # std_msgs/Float64, semi-span wing area [m^2], from users / CLI
WING_AREA_SETPOINT_PCT = "/wing/area/setpoint_pct"  # std_msgs/Float64, % of the fully extended area
WING_AREA_MEASURED = "/wing/area/measured"  # std_msgs/Float64 [m^2], the area of the measured pose
JOINTS_TARGET = "/joints/target"  # sensor_msgs/JointState, IK output [rad]
JOINTS_STATE = "/joints/state"  # sensor_msgs/JointState, calibrated potentiometers [rad, rad/s]
VALVE_COMMAND = "/valve/{joint}/command"  # spanmorph_msgs/ValveCommand [V, DAC counts]
PID_STATE = "/pid/{joint}/state"  # spanmorph_msgs/PidState
RIG_RAW = "/rig/raw"  # spanmorph_msgs/RawSample, ADC counts from the board or the sim
RIG_PRESSURE = "/rig/pressure/{muscle}"  # sensor_msgs/FluidPressure [Pa, absolute]
RIG_SUPPLY = "/rig/supply"  # sensor_msgs/FluidPressure [Pa, absolute], the valves' supply (sim only)
DIAGNOSTICS = "/diagnostics"  # diagnostic_msgs/DiagnosticArray
CLOCK = "/clock"  # rosgraph_msgs/Clock, from valve_driver when it runs the sim clock

PUBLISH_DEPTH = 1000
"""History depth of every publisher [messages]. With reliable QoS a writer keeps this many samples
for a reader that falls behind (a recorder competing for CPU), i.e. 10 s at the default 100 Hz and
1 s at 1 kHz; subscribers of the control loop keep shallow queues so they act on fresh data.
Measured: with depth 10, a 60 s sim run at 10x the default rates lost ~4 % of messages in the bag."""
