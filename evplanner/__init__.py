"""evplanner: energy-aware flight of a simulated Parrot Bebop 2 through a moving ring gate.

Conventions, stated once:
- World frame: ENU-like, z up, gravity -z. Body frame: x forward (nose), y left, z up.
- Quaternions are (x, y, z, w), as PyBullet uses them.
- Camera frame: OpenCV (x right, y down, z along the optical axis).
- Units are SI; names carry them where they are not obvious (`mass_kg`, `omega_rad_s`).
"""

__version__ = "0.1.0"
