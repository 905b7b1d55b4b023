"""The robot model: kinematics (pinocchio) and the body's capsules."""
