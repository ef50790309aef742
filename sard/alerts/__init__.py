"""Sessions, once-per-session webhook alerts and the durable SQLite outbox."""
