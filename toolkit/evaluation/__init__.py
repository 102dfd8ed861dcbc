"""Evaluation: scoring one predictor on one split, bootstrap intervals, aggregation and leaderboard rows."""
