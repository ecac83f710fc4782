"""Screenshots of the viewers in headless Chromium: the docs' pictures and the browser tests' eyes.

- :mod:`.chromium` drives Chromium over the DevTools protocol (real time, so wasm viewers load);
- :mod:`.rerun_web` serves a ``.rrd`` in Rerun's own web viewer (``rerun --serve-web``);
- :mod:`.capture` waits until a page has drawn the scene; :mod:`.pixels` measures and saves pictures;
- ``python -m particleviz.shots`` (``particleviz screenshots``) regenerates ``docs/screens/``.
"""
