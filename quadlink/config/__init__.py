"""Config files: schema and loading; every error names file, key and expectation.

``scenario.load_scenario`` reads a config into one ``Scenario``. Each section is read by its
own module with the one typed reader, ``node.Node``:

- ``yamlfile``: the one bounded YAML reader (configs, what-if gains, sitl_mock scenarios)
- ``node``: the typed reader (file, key path, the keys used) every section is read with
- ``bounds``: what a file may ask for (sizes, rates, durations) and the run-memory check
- ``scenario``: the ``Scenario`` and ``load_scenario``; re-exports the section types
- ``gains``: ``gains:`` and ``load_gains``
- ``rates``: ``rates:`` and ``output.record_hz``
- ``limits``: ``limits:`` and ``metrics:``
- ``reference``: ``reference:`` (the leader's trajectory) and ``formation:``
- ``vehicles``: ``airframe:`` and one ``vehicles[]`` entry
- ``placement``: the fleet and where each vehicle starts
- ``disturbances``: ``disturbances:`` and the paper's presets
- ``attitude``: ``attitude:`` and the response models
- ``flight``: what only ``quadlink fly`` reads (``flight``, ``world``, ``timeouts``,
  ``failsafe``, ``logging``, ``links``)
- ``embedded``: ``sim: embedded``
- ``signing``: reading a MAVLink 2 signing key file
- ``fleet_keys``: every key a loaded config names, read once
- ``flyable``: what ``quadlink fly`` needs of a loaded scenario beyond ``quadlink sim`` (and
  what sitl_mock needs of its rates)

Nothing is imported here: sitl_mock reads its scenarios with ``yamlfile`` alone.
"""
