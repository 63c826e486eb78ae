"""The wire messages, one module per concept; `swarm.core.messages` gathers them.

- `fields`: the field types (ids, ticks, angles, text of a bounded length...), each bound
  written once;
- `base`: `Message`, its msgpack encoding and its one validating decoder;
- `refusals`: how a refused payload is named (`MessageError.reason`);
- `tick`: world <-> agent every tick (`Sense`, `Cmd`, `Busy`);
- `peer`: agent -> agent (`Share`);
- `record`: what the recorder logs (`MapSnapshot`, `Status`, `Truth`, `Event`);
- `control`: joining a run, its settings and the planned faults.
"""
