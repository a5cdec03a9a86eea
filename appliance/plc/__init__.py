"""PLC exchange: fields, the protocol-neutral handshake, and the link contract."""
