"""The twin on the rig's wires: a Tac3D UDP stream, a Robotiq URCap server and a UR controller (RTDE, the
script ports and the dashboard server, for the unmodified ur_rtde) driven by the twin, ur_rtde-shaped
Python adapters for machines without ur_rtde, and hardware in the loop (:mod:`.hil`), which runs the
real backend's own drivers (``twin/real/``) against them."""
