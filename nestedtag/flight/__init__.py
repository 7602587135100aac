"""A real flight: the guidance loop against an autopilot over MAVLink (``fly``, ``mavlink``) with
the boat's GPS (``boat``)."""
