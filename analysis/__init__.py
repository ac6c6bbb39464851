"""qlab analysis: motion forms, slopes, planar motion, learning studies, figures, the reproduce report.

Built on :mod:`lab`; ``lab`` never imports ``analysis``.
"""
