"""qlab analysis: motion forms, slopes, planar motion, learning studies, figures, the reproduce report.

Built on the rest of :mod:`qlab`, which never imports it.
"""
