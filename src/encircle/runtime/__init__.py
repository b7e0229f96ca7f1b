"""The real runtime: UDP multicast transport, one agent process per drone, fleet launcher."""
