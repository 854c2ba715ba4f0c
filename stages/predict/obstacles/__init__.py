"""The obstacle-world front end of competency prediction: the stage predict_obstacles (``__main__``),
the predictors' features and training sources, and the competency model the online service loads."""
