"""Event camera emulation (ESIM-style) and the tonic event layout."""

from evplanner.events.emulator import EVENT_DTYPE, EventCameraParams, EventEmulator, empty_events

__all__ = ["EVENT_DTYPE", "EventCameraParams", "EventEmulator", "empty_events"]
