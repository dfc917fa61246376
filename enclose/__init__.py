"""The ``enclose`` command line, above both packages: :mod:`companion` (the product) and :mod:`sim`.

It lives apart so that the product never imports the simulator: the subcommands that fly a simulation
(``sim``, ``sweep``, ``fake-autopilot``, ``target``, ``demo``, ``bench``) reach :mod:`sim` from here.
"""
