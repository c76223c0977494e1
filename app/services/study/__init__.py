"""The study itself: its stimulus bundles, its texts and settings, the researchers' login."""
