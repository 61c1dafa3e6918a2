"""Gate trackers: the spiking (EV) tracker on events and, later, the depth-image tracker."""
