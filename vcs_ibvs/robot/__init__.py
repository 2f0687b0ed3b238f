"""Robot side: the Pinocchio UR5 model (simulator and UR controller stand-in come later)."""
