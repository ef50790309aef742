"""Where SAR teams look: channels and files beyond the autopilot link and the webhook."""
