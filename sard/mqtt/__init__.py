"""MQTT for a fleet: the durable queue and the publisher (``sard/<vehicle>/…``;
docs/integrations.md)."""
