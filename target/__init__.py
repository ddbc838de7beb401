"""The moving target: publishes its position, velocity and time at its own rate."""
