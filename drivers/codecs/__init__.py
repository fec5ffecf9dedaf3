"""Pure frame codecs: bytes (or CAN messages) in, ``Frame``s out, health counters updated.

No I/O and no clocks here, so every codec is tested with byte strings alone.
``binary`` and ``ascii`` are the serial protocols; ``dbc`` decodes CAN through a DBC file.
"""
