"""One module per recorded-data format; ``services.mapper.readers.read_scans`` dispatches to them."""
