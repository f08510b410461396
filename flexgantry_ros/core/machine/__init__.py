"""The emulated machine: kinematics, drives and encoders, compliant joints, guideways, the laser, protections, and
the correction table its controller applies (with what a table may hold: table_check)."""
