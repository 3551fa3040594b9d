"""The synthetic world, first in the pipeline: causes and blinkers (`.labels`), the timeline of events
(`.timeline`, `.episodes`, `.scenario`), the road (`.route`), the camera (`.render`), and a whole drive
(`.simulate`). numpy only, seeded; imports nothing else of the example."""
