"""The contract between the controller service and the plant: keys, messages, session, robot."""
