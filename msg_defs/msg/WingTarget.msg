# Wing-tip pose target (or measured pose) derived from a span command (eqs 18-19) or from FK.
std_msgs/Header header
float64 span_pct   # span [% of maximum semi-span]
float64 x3         # tip position span-wise [m]
float64 y3         # tip position chord-wise [m]
float64 theta3     # tip (hand) angle from +x0 toward +y0 [rad]
string ik_mode     # IK mode that consumed/produced it: coupled_xy, general_3r or paper_literal
bool reachable     # /wing/target: the mapping's domain check, false if the commanded span lay outside
                   # the operating domain (span_map; saturated to it). No IK runs there: whether the
                   # joints reach the target is inverse_kinematics' (its "ik" diagnostics).
                   # /wing/measured: true (a measured pose).
bool clamped       # /wing/target: the span was saturated to the domain, or theta3 capped (linked
                   # modes); /wing/measured: false
