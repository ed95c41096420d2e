"""The emulated DJI Tello (SDK 2.0 over UDP): `drone` is the behaviour, `server` the sockets."""
