"""CAN side of the control stack: the joint-board protocol codec and the CAN <-> Zenoh gateway."""
