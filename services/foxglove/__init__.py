"""The live Foxglove bridge (docs/foxglove.md): our keys for one robot as Foxglove WebSocket channels, the
fuser's tunables as Foxglove parameters."""
