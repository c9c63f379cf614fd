"""The command-line application of saferl-certify, built on the mathematics of :mod:`certify`.

``cli`` (the ``certify`` command), ``analysis`` (the report builders of ``bound``, ``budget``, ``check`` …),
``pipeline`` (the training stages), ``validate`` (option checks), ``plots``, ``policy_import`` (policies trained
elsewhere) and ``store`` (the shipped and user model folders).  The mathematics never imports this package;
``tests/test_import_direction.py`` holds that rule.
"""
