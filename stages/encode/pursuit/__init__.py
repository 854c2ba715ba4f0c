"""The pursuit front end of the experience encoder: game prefixes as tokens for the generic topic model.

Why in encode: the tokens do for a game prefix what the image words do for a frame — turn an input
into words for the same topic model (:class:`stages.encode.topics.TopicModel`); the text's claim is
that only this front end changes between applications. No encode stage runs them: predict_pursuit
fits them on the agent's history, which it plays itself.
"""
