"""Recruitment: the MTurk and Prolific APIs, HITs and their expiry, Prolific's returns."""
