"""Reporting: the printed forms of saved leaderboards."""
