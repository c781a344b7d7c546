"""The controller service: axis controllers, scenarios, the control loop, and its Zenoh shell."""
