"""Robot kinematic calibration: robot model files, kinematics, identification and reports.

Pure numerics over files and arrays; never talks to hardware or the daemon.
"""
