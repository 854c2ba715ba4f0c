"""The pursuit front end of competency prediction: the stage predict_pursuit (``__main__``), the
agent's history, P(capture) models, the supervisor and the figures."""
