"""Running a fleet: the process table, the process manager, the launcher, its monitor and embedded router."""
