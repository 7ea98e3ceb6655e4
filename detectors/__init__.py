"""Images in, arrays out: blob finding, wand identification and A/B/C ordering (issue 5)."""
