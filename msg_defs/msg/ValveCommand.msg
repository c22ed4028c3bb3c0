# Command to one Festo MPYE proportional valve (one valve per antagonistic PAM pair).
# No standard message carries both the analogue set-point and the 8-bit DAC code it maps to.
std_msgs/Header header
string valve          # valve (= joint) name, e.g. "shoulder"
# joint_pid quantises once (the rig-wide `dac` section); the valve_driver applies exactly
# `dac_counts` and refuses a command whose code is outside the DAC's range or whose output is
# more than half a DAC step from `volts`.
float64 volts         # commanded valve voltage [V], 0..10, within the DAC span; dac.valve_centre
                      # (5 V) = spool centre (both ports closed)
uint8 dac_counts      # the DAC code the valve gets: its output is within half a step of `volts`
