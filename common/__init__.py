"""Pure computation shared by every service: messages, keys, geometry, settings and numeric kernels.

Nothing here performs I/O; the one exception is :mod:`common.transport`, the only module that
imports zenoh.
"""
