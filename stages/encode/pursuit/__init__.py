"""The pursuit front end of the experience encoder: game prefixes as tokens for the generic topic model."""
