"""The pursuit front end of strategy discovery (Chapter 3): the stage cluster_pursuit (``__main__``)
and the pursuit-specific descriptors, analysis, figures and I/O around the domain-agnostic core."""
