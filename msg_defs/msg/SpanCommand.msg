# The rate-limited span command (span_command -> avian_mapping), stamped with the time it is for.
# std_msgs/Float64 (the type of /span/setpoint, what users publish) has no header, and no standard
# message carries a stamped scalar. The stamp travels on through /wing/target to /joints/target, so
# a joint target says which span tick it answers: the lockstep simulation pairs the PID's feedback
# with it by stamp (README, "Lockstep").
std_msgs/Header header   # stamp: node clock (sim time on use_sim_time) of the tick that computed it
float64 span_pct         # span command [% of maximum semi-span]
