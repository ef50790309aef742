"""The daemon: one asyncio TaskGroup wiring every stage together."""
