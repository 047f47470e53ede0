"""The live application: the supervisor's state machine, the mission, its recorder and report."""
