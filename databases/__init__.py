"""The reward databases that ship with qlab (package data; see README.md here)."""
