"""The emulated youBot base: kinematics, driver semantics, network impairment, and its Zenoh shell."""
