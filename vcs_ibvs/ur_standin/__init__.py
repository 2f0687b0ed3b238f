"""
The UR controller stand-in: what ur_rtde 1.6.5 talks to where there is no robot and no URSim.

``ur_controller_sim`` is the process (addresses, threads, the 500 Hz tick, the command line);
``controller`` the simulated controller (status, script, registers, faults), ``motion`` its
arm following the motions, ``safety`` the speed limits, ``rtde_server`` and ``ports`` the
sockets; ``rtde_wire`` the RTDE wire format, ``dashboard`` the dashboard server's commands and
state, ``control_script`` the register protocol of ur_rtde's control script, each without
sockets.
"""
