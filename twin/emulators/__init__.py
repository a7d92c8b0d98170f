"""The twin on the rig's wires: a Tac3D UDP stream and a Robotiq URCap server driven by the
twin, a ur_rtde-shaped adapter over the twin's arm, and hardware in the loop (:mod:`.hil`), which
runs the real backend's own drivers (``twin/real/``) against them."""
