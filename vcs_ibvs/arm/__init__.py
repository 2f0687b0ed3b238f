"""The UR5 arm: its Pinocchio model (ur5), its simulator (sim) and the simulated cell (scene)."""
