"""Bad input to the spanmorph commands: one line on stderr naming what is allowed, exit 2, nothing done.

Each case runs the CLI's ``main()`` in-process with its argv; none gets as far as starting rclpy, a
simulation, or the emulator. The placeholders name files made by the ``files`` fixture.
"""

from __future__ import annotations

import shlex

import pytest

from spanmorph_ros.cli import main

CASES = [
    # spanmorph map
    ('map-config-dir', 'map 50 --config {dir}',
     'spanmorph map: error: --config {dir}: is a directory; allowed a ROS params YAML file'),
    ('map-config-binary', 'map 50 --config {binary}',
     'spanmorph map: error: --config {binary}: not a text file (byte 0xca at offset 0 is not UTF-8); '
     'allowed a ROS params YAML file'),
    ('map-config-nul', 'map 50 --config {nul}',
     'spanmorph map: error: --config {nul}: not a text file (character 0x00 at offset 1); allowed a '
     'ROS params YAML file'),
    ('map-config-yaml-syntax', 'map 50 --config {yaml}',
     "spanmorph map: error: {yaml}:4:4: YAML syntax error: expected ',' or '}', but got ':'"),
    ('map-config-missing', 'map 50 --config {missing}',
     'spanmorph map: error: --config {missing}: no such file or directory'),
    ('map-config-empty-path', "map 50 --config ''",
     'spanmorph map: error: argument --config: an empty path is not allowed; give a file or folder name'),
    ('map-config-not-mapping', 'map 50 --config {list}',
     'spanmorph map: error: {list}: <file>: expected a mapping of node names to {ros__parameters: ...}'),
    ('map-span-24.999999', 'map 24.999999',
     'spanmorph map: error: span 24.999999 % is outside the operating domain; allowed [25, 75] % of '
     'max span'),
    ('map-span-75.0000001', 'map 75.0000001',
     'spanmorph map: error: span 75.0000001 % is outside the operating domain; allowed [25, 75] % of '
     'max span'),
    ('map-span-1e999', 'map 1e999',
     'spanmorph map: error: span 1e999 % is not a finite number; allowed [25, 75] % of max span'),
    ('map-span-minus-inf', 'map -- -inf',
     'spanmorph map: error: span -inf % is not a finite number; allowed [25, 75] % of max span'),
    ('map-span-blank', "map ' '",
     "spanmorph map: error: SPAN ' ' is not a number; allowed [25, 75] % of max span"),
    ('map-span-empty', "map ''",
     "spanmorph map: error: SPAN '' is not a number; allowed [25, 75] % of max span"),
    ('map-span-hex', 'map 0x32',
     "spanmorph map: error: SPAN '0x32' is not a number; allowed [25, 75] % of max span"),
    ('map-mode-empty', "map 50 --mode ''",
     "spanmorph map: error: --mode '' is not allowed; allowed one of coupled_xy, general_3r, paper_literal"),
    ('map-no-span', 'map',
     'spanmorph map: error: give either SPAN or --area'),
    # spanmorph experiment
    ('exp-cycles-1e9', 'experiment single-joint --cycles 1e9 --out {out}',
     'spanmorph experiment single-joint: error: argument --cycles: 1e9 is not in the allowed range '
     '[0.01, 1000] cycles'),
    ('exp-cycles-nan', 'experiment single-joint --cycles nan --out {out}',
     'spanmorph experiment single-joint: error: argument --cycles: nan is not in the allowed range '
     '[0.01, 1000] cycles'),
    ('exp-cycles-inf', 'experiment single-joint --cycles inf --out {out}',
     'spanmorph experiment single-joint: error: argument --cycles: inf is not in the allowed range '
     '[0.01, 1000] cycles'),
    ('exp-cycles-0', 'experiment single-joint --cycles 0 --out {out}',
     'spanmorph experiment single-joint: error: argument --cycles: 0 is not in the allowed range '
     '[0.01, 1000] cycles'),
    ('exp-cycles-negative', 'experiment single-joint --cycles -3 --out {out}',
     'spanmorph experiment single-joint: error: argument --cycles: -3 is not in the allowed range '
     '[0.01, 1000] cycles'),
    ('exp-cycles-text', 'experiment single-joint --cycles abc --out {out}',
     "spanmorph experiment single-joint: error: argument --cycles: 'abc' is not a number; allowed "
     '[0.01, 1000] cycles'),
    ('exp-samples-cap', 'experiment single-joint --cycles 1000 --omega 0.001 --out {out}',
     'spanmorph experiment: error: --cycles 1000 at --omega 0.001 rad/s and --dt 0.01 s is 6.28e+08 '
     'samples per run; allowed at most 1e+06 (cycles <= 1.592)'),
    ('exp-omega-1e-9', 'experiment single-joint --omega 1e-9 --out {out}',
     'spanmorph experiment single-joint: error: argument --omega: 1e-9 is not in the allowed range '
     '[0.001, 100] rad/s'),
    ('exp-omega-0', 'experiment sine-voltage --omega 0 --out {out}',
     'spanmorph experiment sine-voltage: error: argument --omega: 0 is not in the allowed range '
     '[0.001, 100] rad/s'),
    ('exp-omega-nan', 'experiment single-joint --omega nan --out {out}',
     'spanmorph experiment single-joint: error: argument --omega: nan is not in the allowed range '
     '[0.001, 100] rad/s'),
    ('exp-omega-1000', 'experiment single-joint --omega 1000 --out {out}',
     'spanmorph experiment single-joint: error: argument --omega: 1000 is not in the allowed range '
     '[0.001, 100] rad/s'),
    ('exp-omega-vs-dt', 'experiment single-joint --omega 100 --dt 0.1 --out {out}',
     'spanmorph experiment: error: --omega 100 rad/s with --dt 0.1 s gives 0.628 samples per cycle; '
     'allowed at least 10 (omega <= 6.283 rad/s)'),
    ('exp-dt-nan', 'experiment single-joint --dt nan --out {out}',
     'spanmorph experiment single-joint: error: argument --dt: nan is not in the allowed range '
     '[0.0001, 0.1] s'),
    ('exp-dt-1e-9', 'experiment single-joint --dt 1e-9 --out {out}',
     'spanmorph experiment single-joint: error: argument --dt: 1e-9 is not in the allowed range '
     '[0.0001, 0.1] s'),
    ('exp-dt-1', 'experiment single-joint --dt 1 --out {out}',
     'spanmorph experiment single-joint: error: argument --dt: 1 is not in the allowed range '
     '[0.0001, 0.1] s'),
    ('exp-offset-nan', 'experiment single-joint --offset nan --out {out}',
     'spanmorph experiment single-joint: error: argument --offset: nan is not in the allowed range '
     '[0, 10] V'),
    ('exp-offset-11', 'experiment single-joint --offset 11 --out {out}',
     'spanmorph experiment single-joint: error: argument --offset: 11 is not in the allowed range [0, 10] V'),
    ('exp-amplitude-inf', 'experiment single-joint --amplitude inf --out {out}',
     'spanmorph experiment single-joint: error: argument --amplitude: inf is not in the allowed '
     'range [0, 5] V'),
    ('exp-amplitude-negative', 'experiment sine-voltage --amplitude -1 --out {out}',
     'spanmorph experiment sine-voltage: error: argument --amplitude: -1 is not in the allowed range '
     '[0, 5] V'),
    ('exp-u-range', 'experiment sine-voltage --offset 8 --amplitude 3 --out {out}',
     "spanmorph experiment: error: u = 8 +/- 3 V leaves the valve's 0-10 V range"),
    ('exp-seed-negative', 'experiment single-joint --seed -1 --out {out}',
     'spanmorph experiment single-joint: error: argument --seed: -1 is not in the allowed range [0, '
     '2147483647]'),
    ('exp-seed-fraction', 'experiment single-joint --seed 1.5 --out {out}',
     "spanmorph experiment single-joint: error: argument --seed: '1.5' is not an integer; allowed "
     '[0, 2147483647]'),
    ('exp-workers-0', 'experiment single-joint --workers 0 --out {out}',
     'spanmorph experiment single-joint: error: argument --workers: 0 is not in the allowed range [1, 64]'),
    ('exp-workers-negative', 'experiment single-joint --workers -3 --out {out}',
     'spanmorph experiment single-joint: error: argument --workers: -3 is not in the allowed range [1, 64]'),
    ('exp-workers-1000', 'experiment single-joint --workers 1000 --out {out}',
     'spanmorph experiment single-joint: error: argument --workers: 1000 is not in the allowed range '
     '[1, 64]'),
    ('exp-pressures-empty', "experiment single-joint --pressures '' --out {out}",
     "spanmorph experiment: error: --pressures '': each must be a positive number of bar"),
    ('exp-pressures-nan', 'experiment single-joint --pressures nan --out {out}',
     "spanmorph experiment: error: --pressures 'nan': each must be a positive number of bar"),
    ('exp-pressures-negative', 'experiment single-joint --pressures=-1 --out {out}',
     "spanmorph experiment: error: --pressures '-1': each must be a positive number of bar"),
    ('exp-pressures-inf', 'experiment single-joint --pressures inf --out {out}',
     "spanmorph experiment: error: --pressures 'inf': each must be a positive number of bar"),
    ('exp-pressures-text', 'experiment single-joint --pressures 1,,2,x --out {out}',
     "spanmorph experiment: error: --pressures '1,,2,x': expected comma-separated numbers in bar"),
    ('exp-pressures-too-many', 'experiment single-joint --pressures ' + ','.join(['1'] * 21) + ' --out {out}',
     'spanmorph experiment: error: --pressures: 21 pressures; allowed at most 20'),
    ('exp-pressures-above-limit', 'experiment sine-voltage --pressures 7 --out {out}',
     "spanmorph experiment: error: supply 7 bar exceeds the shoulder muscles' limit 6 bar; allowed "
     '(0, 6] bar'),
    ('exp-joint-unknown', 'experiment single-joint --joint wrist --out {out}',
     "spanmorph experiment single-joint: error: argument --joint: invalid choice: 'wrist' (choose "
     "from 'shoulder', 'elbow')"),
    ('exp-config-dir', 'experiment single-joint --config {dir} --out {out}',
     'spanmorph experiment: error: --config {dir}: is a directory; allowed a ROS params YAML file'),
    ('exp-config-binary', 'experiment single-joint --config {binary} --out {out}',
     'spanmorph experiment: error: --config {binary}: not a text file (byte 0xca at offset 0 is not '
     'UTF-8); allowed a ROS params YAML file'),
    ('exp-config-yaml-syntax', 'experiment single-joint --config {yaml} --out {out}',
     "spanmorph experiment: error: {yaml}:4:4: YAML syntax error: expected ',' or '}', but got ':'"),
    ('exp-config-missing', 'experiment single-joint --config {missing} --out {out}',
     'spanmorph experiment: error: --config {missing}: no such file or directory'),
    ('exp-out-file', 'experiment single-joint --cycles 0.01 --pressures 1 --out {file}',
     'spanmorph experiment: error: --out {file}: exists and is not a folder'),
    ('exp-out-empty', "experiment single-joint --out ''",
     'spanmorph experiment single-joint: error: argument --out: an empty path is not allowed; give a '
     'file or folder name'),
    ('exp-out-uncreatable', 'experiment single-joint --cycles 0.01 --pressures 1 --out {file}/sub',
     'spanmorph experiment: error: --out {file}/sub: cannot create the folder: Not a directory'),
    ('exp-out-missing', 'experiment single-joint',
     'spanmorph experiment single-joint: error: the following arguments are required: --out'),
    ('exp-kind-missing', 'experiment',
     'spanmorph experiment: error: the following arguments are required: KIND'),
    # spanmorph setpoint (refused before rclpy starts)
    ('sp-area-beyond', 'setpoint --area 0.3',
     'spanmorph setpoint: error: area 0.3 m^2 is outside what the wing reaches; allowed [0.0893, 0.1216] m^2 '
     '(spans 25-75 %)'),
    ('sp-area-nan', 'setpoint --area nan',
     'spanmorph setpoint: error: area nan m^2 is not a finite number; allowed [0.0893, 0.1216] m^2 '
     '(spans 25-75 %)'),
    ('sp-area-text', 'setpoint --area big',
     "spanmorph setpoint: error: --area 'big' is not a number; allowed [0.0893, 0.1216] m^2"),
    ('sp-span-and-area', 'setpoint 50 --area 0.1',
     'spanmorph setpoint: error: give one of a SPAN value, --area or profile options (--profile, --offset, '
     '...)'),
    ('map-area-small', 'map --area 0.05',
     'spanmorph map: error: area 0.05 m^2 is outside what the wing reaches; allowed [0.0893, 0.1216] m^2 '
     '(spans 25-75 %)'),
    ('map-area-inf', 'map --area inf',
     'spanmorph map: error: area inf m^2 is not a finite number; allowed [0.0893, 0.1216] m^2 (spans '
     '25-75 %)'),
    ('map-span-and-area', 'map 50 --area 0.1', 'spanmorph map: error: give either SPAN or --area'),
    ('sp-span-24.999999', 'setpoint 24.999999',
     'spanmorph setpoint: error: span 24.999999 % is outside the operating domain; allowed [25, 75] '
     '% of max span'),
    ('sp-span-90', 'setpoint 90',
     'spanmorph setpoint: error: span 90 % is outside the operating domain; allowed [25, 75] % of max span'),
    ('sp-span-nan', 'setpoint nan',
     'spanmorph setpoint: error: span nan % is not a finite number; allowed [25, 75] % of max span'),
    ('sp-span-text', 'setpoint sixty',
     "spanmorph setpoint: error: SPAN 'sixty' is not a number; allowed [25, 75] % of max span"),
    ('sp-span-empty', "setpoint ''",
     "spanmorph setpoint: error: SPAN '' is not a number; allowed [25, 75] % of max span"),
    ('sp-nothing', 'setpoint',
     'spanmorph setpoint: error: give one of a SPAN value, --area or profile options (--profile, --offset, '
     '...)'),
    ('sp-span-and-profile', 'setpoint 50 --offset 40',
     'spanmorph setpoint: error: give one of a SPAN value, --area or profile options (--profile, --offset, '
     '...)'),
    ('sp-timeout-nan', 'setpoint 50 --timeout nan',
     'spanmorph setpoint: error: argument --timeout: nan is not in the allowed range [0.01, 3600] s'),
    ('sp-timeout-negative', 'setpoint 50 --timeout -1',
     'spanmorph setpoint: error: argument --timeout: -1 is not in the allowed range [0.01, 3600] s'),
    ('sp-timeout-0', 'setpoint 50 --timeout 0',
     'spanmorph setpoint: error: argument --timeout: 0 is not in the allowed range [0.01, 3600] s'),
    ('sp-timeout-1e300', 'setpoint 50 --timeout 1e300',
     'spanmorph setpoint: error: argument --timeout: 1e300 is not in the allowed range [0.01, 3600] s'),
    ('sp-timeout-text', 'setpoint 50 --timeout soon',
     "spanmorph setpoint: error: argument --timeout: 'soon' is not a number; allowed [0.01, 3600] s"),
    ('sp-offset-nan', 'setpoint --offset nan',
     'spanmorph setpoint: error: argument --offset: nan is not in the allowed range [0, 100] %'),
    ('sp-offset-inf', 'setpoint --offset inf',
     'spanmorph setpoint: error: argument --offset: inf is not in the allowed range [0, 100] %'),
    ('sp-offset-negative', 'setpoint --offset -5',
     'spanmorph setpoint: error: argument --offset: -5 is not in the allowed range [0, 100] %'),
    ('sp-offset-101', 'setpoint --offset 101',
     'spanmorph setpoint: error: argument --offset: 101 is not in the allowed range [0, 100] %'),
    ('sp-amplitude-51', 'setpoint --amplitude 51',
     'spanmorph setpoint: error: argument --amplitude: 51 is not in the allowed range [0, 50] %'),
    ('sp-omega-1e9', 'setpoint --omega 1e9',
     'spanmorph setpoint: error: argument --omega: 1e9 is not in the allowed range [0, 100] rad/s'),
    ('sp-ramp-rate-0', 'setpoint --ramp-rate 0',
     'spanmorph setpoint: error: argument --ramp-rate: 0 is not in the allowed range [0.001, 10000] %/s'),
    ('sp-start-time-negative', 'setpoint --start-time -1',
     'spanmorph setpoint: error: argument --start-time: -1 is not in the allowed range [0, 1e+06] s'),
    ('sp-level-nan', 'setpoint --level nan',
     'spanmorph setpoint: error: argument --level: nan is not in the allowed range [0, 100] %'),
    ('sp-profile-unknown', 'setpoint --profile sinus',
     "spanmorph setpoint: error: argument --profile: invalid choice: 'sinus' (choose from 'hold', "
     "'step', 'ramp', 'sine', 'csv')"),
    ('sp-config-dir', 'setpoint 50 --config {dir}',
     'spanmorph setpoint: error: --config {dir}: is a directory; allowed a ROS params YAML file'),
    ('sp-config-binary', 'setpoint 50 --config {binary}',
     'spanmorph setpoint: error: --config {binary}: not a text file (byte 0xca at offset 0 is not '
     'UTF-8); allowed a ROS params YAML file'),
    ('sp-config-yaml-syntax', 'setpoint 50 --config {yaml}',
     "spanmorph setpoint: error: {yaml}:4:4: YAML syntax error: expected ',' or '}', but got ':'"),
    ('sp-config-empty-path', "setpoint 50 --config ''",
     'spanmorph setpoint: error: argument --config: an empty path is not allowed; give a file or '
     'folder name'),
    # spanmorph plot
    ('plot-path-empty', "plot '' -o {tmp}/f.png",
     'spanmorph plot: error: argument PATH: an empty path is not allowed; give a file or folder name'),
    ('plot-path-missing', 'plot {missing} -o {tmp}/f.png',
     'spanmorph plot: error: {missing}: no such file or folder'),
    ('plot-path-not-bag', 'plot {file} -o {tmp}/f.png',
     'spanmorph plot: error: {file}: not a bag (expected a bag folder or an .mcap file)'),
    ('plot-out-empty', "plot {dir} -o ''",
     'spanmorph plot: error: argument -o/--output: an empty path is not allowed; give a file or folder name'),
    ('plot-out-dir', 'plot {dir} -o {dir}',
     'spanmorph plot: error: -o {dir}: is a folder; allowed a figure file (.png, .pdf, .svg)'),
    ('plot-out-folder-missing', 'plot {dir} -o {missing}/f.png',
     'spanmorph plot: error: {missing}/f.png: folder {missing} does not exist'),
    ('plot-start-nan', 'plot {dir} -o {tmp}/f.png --start nan',
     'spanmorph plot: error: start: NaN is not allowed; allowed [0, 1e+07] s'),
    ('plot-start-negative', 'plot {dir} -o {tmp}/f.png --start -1',
     'spanmorph plot: error: start: -1.0 is out of range; allowed [0, 1e+07] s'),
    ('plot-end-inf', 'plot {dir} -o {tmp}/f.png --end inf',
     'spanmorph plot: error: end: inf is out of range; allowed [0, 1e+07] s'),
    ('plot-dpi-0', 'plot {dir} -o {tmp}/f.png --dpi 0',
     'spanmorph plot: error: dpi: 0 is out of range; allowed [30, 1200] dpi'),
    ('plot-dpi-100000', 'plot {dir} -o {tmp}/f.png --dpi 100000',
     'spanmorph plot: error: dpi: 100000 is out of range; allowed [30, 1200] dpi'),
    ('plot-dpi-text', 'plot {dir} -o {tmp}/f.png --dpi high',
     "spanmorph plot: error: argument --dpi: invalid int value: 'high'"),
    ('plot-min-fit-r2-2', 'plot {dir} -o {tmp}/f.png --min-fit-r2 2',
     'spanmorph plot: error: min_fit_r2: 2.0 is out of range; allowed [0, 1]'),
    # spanmorph sysid sweep (refused before any simulation)
    ('sysid-supply-nan', 'sysid sweep --backend sim --supply nan --out {out}',
     'spanmorph sysid: error: --supply nan bar is not in the allowed range [0.1, 20] bar gauge'),
    ('sysid-supply-negative', 'sysid sweep --backend sim --supply -1 --out {out}',
     'spanmorph sysid: error: --supply -1 bar is not in the allowed range [0.1, 20] bar gauge'),
    ('sysid-supply-100', 'sysid sweep --backend sim --supply 100 --out {out}',
     'spanmorph sysid: error: --supply 100 bar is not in the allowed range [0.1, 20] bar gauge'),
    ('sysid-supply-above-limit', 'sysid sweep --backend sim --supply 7 --out {out}',
     "spanmorph sysid: error: --supply 7 bar exceeds the shoulder muscles' limit 6 bar; allowed (0, 6] bar"),
    ('sysid-workers-0', 'sysid sweep --backend sim --workers 0 --out {out}',
     'spanmorph sysid sweep: error: argument --workers: 0 is not in the allowed range [1, 64]'),
    ('sysid-workers-negative', 'sysid sweep --backend sim --workers -1 --out {out}',
     'spanmorph sysid sweep: error: argument --workers: -1 is not in the allowed range [1, 64]'),
    ('sysid-freqs-empty', "sysid sweep --backend sim --freqs '' --out {out}",
     'spanmorph sysid: error: bad sweep option freqs: need distinct frequencies, got ()'),
    ('sysid-freqs-nan', 'sysid sweep --backend sim --freqs nan --out {out}',
     'spanmorph sysid: error: bad sweep option freqs[0]: NaN is not allowed; allowed [0.001, 10000] rad/s'),
    ('sysid-freqs-1e9', 'sysid sweep --backend sim --freqs 1e9 --out {out}',
     'spanmorph sysid: error: bad sweep option freqs[0]: 1000000000.0 is out of range; allowed '
     '[0.001, 10000] rad/s'),
    ('sysid-freqs-text', 'sysid sweep --backend sim --freqs 1,x --out {out}',
     "spanmorph sysid: error: --freqs '1,x': expected comma-separated numbers"),
    ('sysid-freqs-nyquist', 'sysid sweep --backend sim --freqs 200 --out {out}',
     'spanmorph sysid: error: 200 rad/s is at or above the Nyquist limit pi/dt = 157.1 rad/s for '
     'sampling at 50 Hz (dt = 0.02 s)'),
    ('sysid-bands-reversed', 'sysid sweep --backend sim --bands 3-1 --out {out}',
     "spanmorph sysid: error: bad sweep option bands[0]: band '3-1': expected LO-HI in rad/s, e.g. 1-3"),
    ('sysid-cycles-1e9', 'sysid sweep --backend sim --cycles 1e9 --out {out}',
     'spanmorph sysid: error: bad sweep option cycles: 1000000000.0 is out of range; allowed [0.5, 1000]'),
    ('sysid-window-1e9', 'sysid sweep --backend sim --window 1e9 --out {out}',
     'spanmorph sysid: error: bad sweep option window: 1000000000.0 is out of range; allowed [0, 10000] s'),
    ('sysid-settle-inf', 'sysid sweep --backend sim --settle inf --out {out}',
     'spanmorph sysid: error: bad sweep option settle_time: inf is out of range; allowed [0, 10000] s'),
    ('sysid-dt-0', 'sysid sweep --backend sim --dt 0 --out {out}',
     'spanmorph sysid: error: bad sweep option dt: 0.0 is out of range; allowed [0.0001, 1] s'),
    ('sysid-amplitude-nan', 'sysid sweep --backend sim --amplitude nan --out {out}',
     'spanmorph sysid: error: bad sweep option amplitude: NaN is not allowed; allowed [0.01, 5] V'),
    ('sysid-seed-negative', 'sysid sweep --backend sim --seed -1 --out {out}',
     'spanmorph sysid: error: bad sweep option seed: -1 is out of range; allowed [0, 2.14748e+09]'),
    ('sysid-u-centre-nan', 'sysid sweep --backend bag --bag {dir} --u-centre nan --out {out}',
     'spanmorph sysid: error: bad sweep option u_centre: NaN is not allowed; allowed [0, 10] V'),
    ('sysid-joint-empty', "sysid sweep --backend sim --joint '' --out {out}",
     "spanmorph sysid: error: --joint '': expected distinct names from shoulder, elbow"),
    ('sysid-joint-unknown', 'sysid sweep --backend sim --joint knee --out {out}',
     "spanmorph sysid: error: --joint 'knee': expected distinct names from shoulder, elbow"),
    ('sysid-joint-twice', 'sysid sweep --backend sim --joint shoulder,shoulder --out {out}',
     "spanmorph sysid: error: --joint 'shoulder,shoulder': expected distinct names from shoulder, elbow"),
    ('sysid-config-dir', 'sysid sweep --backend sim --config {dir} --out {out}',
     'spanmorph sysid: error: --config {dir}: is a directory; allowed a ROS params YAML file'),
    ('sysid-config-binary', 'sysid sweep --backend sim --config {binary} --out {out}',
     'spanmorph sysid: error: --config {binary}: not a text file (byte 0xca at offset 0 is not '
     'UTF-8); allowed a ROS params YAML file'),
    ('sysid-config-yaml-syntax', 'sysid sweep --backend sim --config {yaml} --out {out}',
     "spanmorph sysid: error: {yaml}:4:4: YAML syntax error: expected ',' or '}', but got ':'"),
    ('sysid-config-missing', 'sysid sweep --backend sim --config {missing} --out {out}',
     'spanmorph sysid: error: --config {missing}: no such file or directory'),
    ('sysid-out-empty', "sysid sweep --backend sim --out ''",
     'spanmorph sysid sweep: error: argument --out: an empty path is not allowed; give a file or '
     'folder name'),
    ('sysid-out-file', 'sysid sweep --backend sim --out {file}',
     'spanmorph sysid: error: --out {file}: exists and is not a directory'),
    ('sysid-bag-missing', 'sysid sweep --backend bag --bag {missing} --out {out}',
     'spanmorph sysid: error: {missing}: no such file or folder'),
    ('sysid-bag-not-bag', 'sysid sweep --backend bag --bag {file} --out {out}',
     'spanmorph sysid: error: {file}: not a bag (expected a bag folder or an .mcap file)'),
    ('sysid-bag-without-path', 'sysid sweep --backend bag --out {out}',
     'spanmorph sysid: error: --backend bag needs --bag PATH'),
    ('sysid-serial-without-live', 'sysid sweep --backend serial --out {out}',
     'spanmorph sysid: error: --backend serial runs through the live graph: add --live'),
    ('sysid-port-without-live', 'sysid sweep --backend sim --port /dev/ttyUSB0 --out {out}',
     'spanmorph sysid: error: --port is for --live --backend serial'),
    # spanmorph tune
    ('tune-model-missing', 'tune --model {missing} --band 1-3 --method imc --closed-loop-tau 0.3 -o {gains}',
     'spanmorph tune: error: {missing}: cannot read a results file: [Errno 2] No such file or '
     "directory: '{missing}'"),
    ('tune-model-dir', 'tune --model {dir} --band 1-3 --method imc --closed-loop-tau 0.3 -o {gains}',
     "spanmorph tune: error: {dir}: cannot read a results file: [Errno 21] Is a directory: '{dir}'"),
    ('tune-model-binary', 'tune --model {binary} --band 1-3 --method imc --closed-loop-tau 0.3 -o {gains}',
     "spanmorph tune: error: {binary}: cannot read a results file: 'utf-8' codec can't decode byte "
     '0xca in position 0: invalid continuation byte'),
    ('tune-model-empty-path', "tune --model '' --band 1-3 --method imc --closed-loop-tau 0.3 -o {gains}",
     'spanmorph tune: error: argument --model: an empty path is not allowed; give a file or folder name'),
    ('tune-tau-nan', 'tune --model {file} --band 1-3 --method imc --closed-loop-tau nan -o {gains}',
     'spanmorph tune: error: closed_loop_tau: NaN is not allowed; allowed [0.001, 1000] s'),
    ('tune-tau-negative', 'tune --model {file} --band 1-3 --method imc --closed-loop-tau -1 -o {gains}',
     'spanmorph tune: error: closed_loop_tau: -1.0 is out of range; allowed [0.001, 1000] s'),
    ('tune-loop-delay-inf',
     'tune --model {file} --band 1-3 --method imc --closed-loop-tau 0.3 --loop-delay inf -o {gains}',
     'spanmorph tune: error: loop_delay: inf is out of range; allowed [0, 1] s'),
    ('tune-method-unknown',
     'tune --model {file} --band 1-3 --method ziegler --closed-loop-tau 0.3 -o {gains}',
     "spanmorph tune: error: argument --method: invalid choice: 'ziegler' (choose from 'imc', 'skogestad')"),
    ('tune-output-empty', "tune --model {file} --band 1-3 --method imc --closed-loop-tau 0.3 -o ''",
     'spanmorph tune: error: argument -o/--output: an empty path is not allowed; give a file or folder name'),
    # spanmorph mcu-emulator (refused before the emulator starts)
    ('mcu-baud-0', 'mcu-emulator --baud 0',
     'spanmorph mcu-emulator: error: baudrate: 0 is out of range; allowed [9600, 2e+06] baud'),
    ('mcu-baud-negative', 'mcu-emulator --baud -1',
     'spanmorph mcu-emulator: error: baudrate: -1 is out of range; allowed [9600, 2e+06] baud'),
    ('mcu-baud-text', 'mcu-emulator --baud fast',
     "spanmorph mcu-emulator: error: argument --baud: invalid int value: 'fast'"),
    ('mcu-firmware-id-bad-hex', 'mcu-emulator --firmware-id 0xZZ',
     "spanmorph mcu-emulator: error: argument --firmware-id: '0xZZ' is not an integer (e.g. 42 or 0x2A)"),
    ('mcu-firmware-id-negative', 'mcu-emulator --firmware-id -1',
     'spanmorph mcu-emulator: error: firmware_id: -1 is out of range; allowed [0, 4.29497e+09]'),
    ('mcu-protocol-no-minor', 'mcu-emulator --protocol 1',
     "spanmorph mcu-emulator: error: --protocol '1': expected MAJOR.MINOR, e.g. 1.0"),
    ('mcu-protocol-999', 'mcu-emulator --protocol 999.999',
     'spanmorph mcu-emulator: error: major: 999 is out of range; allowed [0, 255]'),
    ('mcu-seed-negative', 'mcu-emulator --seed -1',
     'spanmorph mcu-emulator: error: seed: -1 is out of range; allowed [0, 2.14748e+09]'),
    ('mcu-fault-stall-nan', 'mcu-emulator --fault stall=nan',
     "spanmorph mcu-emulator: error: argument --fault: fault 'stall=nan': the duration must be in "
     '(0, 3600000] ms'),
    ('mcu-fault-stall-0', 'mcu-emulator --fault stall=0',
     "spanmorph mcu-emulator: error: argument --fault: fault 'stall=0': the duration must be in (0, "
     '3600000] ms'),
    ('mcu-fault-at-nan', 'mcu-emulator --fault stall=10@nan',
     "spanmorph mcu-emulator: error: argument --fault: fault 'stall=10@nan': @nan is not in the "
     'allowed range [0, 86400] s'),
    ('mcu-fault-at-negative', 'mcu-emulator --fault stall=10@-1',
     "spanmorph mcu-emulator: error: argument --fault: fault 'stall=10@-1': @-1 is not in the "
     'allowed range [0, 86400] s'),
    ('mcu-fault-at-inf', 'mcu-emulator --fault unplug=10@inf',
     "spanmorph mcu-emulator: error: argument --fault: fault 'unplug=10@inf': @inf is not in the "
     'allowed range [0, 86400] s'),
    ('mcu-fault-corrupt-nan', 'mcu-emulator --fault corrupt=nan',
     'spanmorph mcu-emulator: error: fault corrupt: NaN is not allowed; allowed [0, 1]'),
    ('mcu-fault-corrupt-2', 'mcu-emulator --fault corrupt=2',
     'spanmorph mcu-emulator: error: fault corrupt: 2.0 is out of range; allowed [0, 1]'),
    ('mcu-fault-drop-negative', 'mcu-emulator --fault drop=-0.1',
     'spanmorph mcu-emulator: error: fault drop: -0.1 is out of range; allowed [0, 1]'),
    ('mcu-fault-garbage-text', 'mcu-emulator --fault garbage=lots',
     "spanmorph mcu-emulator: error: argument --fault: fault 'garbage=lots': 'lots' is not a number"),
    ('mcu-fault-at-text', 'mcu-emulator --fault stall=10@soon',
     "spanmorph mcu-emulator: error: argument --fault: fault 'stall=10@soon': @soon is not a number "
     'of seconds'),
    ('mcu-fault-line-with-time', 'mcu-emulator --fault corrupt=0.1@5',
     "spanmorph mcu-emulator: error: argument --fault: fault 'corrupt=0.1@5': only stall and unplug "
     'take @SECONDS'),
    ('mcu-fault-unknown', 'mcu-emulator --fault bogus=1',
     "spanmorph mcu-emulator: error: argument --fault: fault 'bogus=1': expected NAME=VALUE with "
     'NAME one of corrupt, garbage, drop, truncate, stall, unplug'),
    ('mcu-config-dir', 'mcu-emulator --config {dir}',
     'spanmorph mcu-emulator: error: --config {dir}: is a directory; allowed a ROS params YAML file'),
    ('mcu-config-binary', 'mcu-emulator --config {binary}',
     'spanmorph mcu-emulator: error: --config {binary}: not a text file (byte 0xca at offset 0 is '
     'not UTF-8); allowed a ROS params YAML file'),
    ('mcu-config-yaml-syntax', 'mcu-emulator --config {yaml}',
     "spanmorph mcu-emulator: error: {yaml}:4:4: YAML syntax error: expected ',' or '}', but got ':'"),
    ('mcu-link-empty', "mcu-emulator --link ''",
     'spanmorph mcu-emulator: error: argument --link: an empty path is not allowed; give a file or '
     'folder name'),
    # spanmorph experiment avian-rate
    ('ar-rate-zero', 'experiment avian-rate --rates 0 --out {out}',
     "spanmorph experiment: error: --rates '0': each must be in [0.01, 10000] %/s"),
    ('ar-rate-text', 'experiment avian-rate --rates a --out {out}',
     "spanmorph experiment: error: --rates 'a': expected comma-separated numbers in %/s"),
    ('ar-from-out-of-domain', 'experiment avian-rate --from 10 --out {out}',
     'spanmorph experiment: error: span 10 % is outside the operating domain; allowed [25, 75] % of max '
     'span'),
    ('ar-step-too-small', 'experiment avian-rate --from 50 --to 50.5 --out {out}',
     'spanmorph experiment: error: --from 50 --to 50.5: at least 1 % of span apart'),
    # spanmorph calibrate pots
    ('calibrate-pots-no-backend', 'calibrate pots -o {out}',
     'spanmorph calibrate pots: error: one of the arguments --sim --serial is required'),
    ('calibrate-pots-noise-negative', 'calibrate pots --sim --noise-max -1 -o {out}',
     'spanmorph calibrate pots: error: argument --noise-max: -1 is not in the allowed range [0, 10000] '
     'counts'),
    ('calibrate-pots-unknown-stop',
     'calibrate pots --sim --set potentiometer_publisher:end_stops.wrist:=[0.0,1.0] -o {out}',
     'spanmorph calibrate: error: set potentiometer_publisher:end_stops.wrist:=[0.0,1.0]: '
     'end_stops.wrist is not a parameter of potentiometer_publisher; closest: end_stops.margin'),
    ('calibrate-pots-stops-reversed',
     'calibrate pots --sim --set potentiometer_publisher:end_stops.elbow:=[2.0,1.0] -o {out}',
     'spanmorph calibrate: error: end_stops.elbow: the lower stop must be below the upper one, got '
     '[2, 1] rad'),
    ('calibrate-pots-output-dir', 'calibrate pots --sim -o {dir}',
     'spanmorph calibrate: error: -o {dir}: is a directory; give the params file to write'),
    # the dispatcher
    ('cli-unknown-command', 'fly',
     "spanmorph: error: argument COMMAND: invalid choice: 'fly' (choose from 'map', 'experiment', "
     "'bringup', 'setpoint', 'record', 'bag', 'plot', 'mcu-emulator', 'sysid', 'tune', 'calibrate')"),
]
"""(id, argv with placeholders, the whole stderr line expected)."""


@pytest.fixture()
def files(tmp_path):
    """Placeholder -> path: a folder, a binary file, a file with a NUL, a YAML syntax error, ..."""
    paths = {name: tmp_path / name for name in ("dir", "binary", "nul", "yaml", "missing", "file", "list",
                                                "out", "gains")}
    paths["dir"].mkdir()
    paths["binary"].write_bytes(bytes([0xCA, 0xFE, 0xBA, 0xBE, 0, 1, 2]))
    paths["nul"].write_text("a\0b: 1\n")
    paths["yaml"].write_text("/**:\n  ros__parameters:\n    geometry: {a: 1\n  x: [\n")  # line 4: a ':'
    paths["file"].write_text("x\n")
    paths["list"].write_text("- 1\n")
    return {"{" + name + "}": str(path) for name, path in paths.items()} | {"{tmp}": str(tmp_path)}


def fill(text: str, files: dict[str, str]) -> str:
    for placeholder, path in files.items():
        text = text.replace(placeholder, path)
    return text


@pytest.mark.parametrize(("argv", "expected"), [pytest.param(a, e, id=i) for i, a, e in CASES])
def test_bad_input_is_one_line_exit_2(argv, expected, files, capsys, tmp_path):
    before = sorted(tmp_path.rglob("*"))
    assert main([fill(a, files) for a in shlex.split(argv)]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err == fill(expected, files) + "\n"
    assert sorted(tmp_path.rglob("*")) == before  # no output folder, figure or gains file written


def test_the_cases_are_distinct():
    assert len({i for i, _, _ in CASES}) == len({a for _, a, _ in CASES}) == len(CASES)
