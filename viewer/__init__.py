"""The meshcat viewer: flow tubes, world state and live likelihoods in the browser.

``scene`` (pure geometry → meshcat commands, one ``send``), ``view`` (what
changed since the last frame), ``live`` (the Zenoh subscriber process behind
``pft view ROBOT``), ``static`` (self-contained HTML pages), ``plot``
(matplotlib figures), ``screenshot`` and ``loadtest`` (headless Chromium,
render rate and lag). See ``docs/viewer.md``.
"""
