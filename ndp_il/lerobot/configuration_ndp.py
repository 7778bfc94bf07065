"""Placeholder: the NDP policy config for lerobot."""
