"""``uanoa-deploy``: put the companion on a real boat.

- ``config``: the companion's TOML config file (``/etc/uanoa/companion.toml``), validated with errors
  that name the key and the fix;
- ``systemd``: unit-name escaping and the ``uanoa-companion.service`` unit;
- ``install``: writes config, unit and sysusers entry under a root folder, never over a different file
  unless forced;
- ``export``: a checkpoint as TorchScript (and ONNX where the ``onnx`` package exists), and
  ``TorchScriptPolicy``, which runs it behind the ``act()`` interface;
- ``preflight``: PASS/FAIL checks against the live vehicle before the first launch;
- ``cli``: the ``uanoa-deploy`` command.

See docs/deployment.md.
"""
