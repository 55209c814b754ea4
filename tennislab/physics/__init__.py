"""Tennis physics: the ball's flight, its bounces and the net, racket impacts, launcher, forecasts.

- ball: BallParams and the batched eq. 10 flight (drag, Magnus, gravity) with RK4.
- surface: one impulse model for every contact, the court presets (hard, clay, grass).
- world: BallFlight.step, N balls through one physics step, contacts reported as StepEvents.
- racket: swept_racket_hit, continuous-time racket-ball impact over one physics step.
- launcher: sample_launches, the paper's ball machine, seeded and batched.
- forecast: positions at the next control frames, and where a shot will bounce.
"""
