"""The hardware bridge: robot topics over Zenoh <-> ODrive CAN Simple frames on a CAN bus.

``lookout.bridge.loop`` is the bridge process (``lookout bridge``), ``lookout.bridge.emulator`` the device emulator
(``lookout can-sim``), ``lookout.bridge.protocol`` the DBC-backed frame codec. Kept light: nothing is
imported here.
"""
