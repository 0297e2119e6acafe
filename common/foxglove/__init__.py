"""Our messages as Foxglove schemas (docs/foxglove.md): pure conversions shared by the live bridge
(``services/foxglove``) and the MCAP recorder (``tools/record.py``)."""
