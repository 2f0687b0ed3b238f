"""
The UR controller stand-in: what ur_rtde 1.6.5 talks to where there is no robot and no URSim.

``ur_controller_sim`` is the process (ports, threads, the 500 Hz tick, fault injection);
``rtde_wire`` the RTDE wire format, ``dashboard`` the dashboard server's commands and state,
``control_script`` the register protocol of ur_rtde's control script, each without sockets.
"""
