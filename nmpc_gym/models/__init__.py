"""Plant physics shared by the simulators and the controllers."""
