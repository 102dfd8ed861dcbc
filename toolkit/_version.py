"""The toolkit's version (part of every job key and every leaderboard row)."""

__version__ = "0.1.0"
