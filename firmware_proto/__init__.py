"""The mocap-rig trigger board: wire protocol, hardware-free core, RP2040 firmware.

Everything in this package (except ``firmware/``'s hardware modules) runs on both
CPython and MicroPython.
"""
