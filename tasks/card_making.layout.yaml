# Workspace layout of tasks/card_making.aog for the synthetic human (envs/synthetic.py).
# Fitted to actor A of the public Kinect dataset: positions are the means of the clips' start
# (rest) and end (items) points, in the Kinect camera frame (x lateral, y up, z away from the
# camera). Durations are seconds for a subject of speed 1; bench/synthetic_fit.py checks the fit.
task: card_making
units: cm
frame: kinect_camera
up: [0, 1, 0]
rest: [-9.3, -5.8, 77.8]          # the hand between actions, in front of the body

places:                           # the items on the table (where the reach clips end)
  card:          [23.7, -4.4, 86.1]
  red_sharpie:   [15.4, -5.3, 60.2]
  baymax:        [28.0, -5.5, 74.1]
  scissors:      [-26.4, -4.9, 71.5]
  glue:          [-14.5, -8.7, 51.8]
  black_sharpie: [-1.1, -6.1, 55.2]
  work:          [-11.0, -5.5, 78.5]   # where an item is brought back to

actions:
  # Reaches: duration (s) holds for a reach as long as from rest to the item (or `distance`, cm);
  # lift (cm) and the curve/overshoot multipliers follow the mid-points of actor A's reach clips.
  take_card:          {motion: reach_and_take, to: card, duration: 1.80, lift: 4.1}
  take_red_sharpie:   {motion: reach_and_take, to: red_sharpie, duration: 1.47, lift: 4.0, curve: 0.5}
  take_baymax:        {motion: reach_and_take, to: baymax, duration: 1.52, lift: 5.8}
  take_scissors:      {motion: reach_and_take, to: scissors, duration: 1.20, lift: 1.0, curve: 2.5, overshoot: 4.0}
  take_glue:          {motion: reach_and_take, to: glue, duration: 1.45, lift: 1.7, curve: 2.0, overshoot: 3.0}
  take_black_sharpie: {motion: reach_and_take, to: black_sharpie, duration: 1.30, lift: 1.2, curve: 0.5}
  bring_back:         {motion: bring_back, to: work, duration: 1.19, distance: 28.2, lift: 3.8, curve: 0.2}
  # Manipulations move the hand relative to where it is: by (to - from), pulled 30% of the way
  # back to their site (from, to: the means of actor A's clip starts and ends).
  draw_lines:     {motion: drawing, from: [-6.7, -5.5, 84.9], to: [-12.3, -5.2, 87.2], duration: 2.41}
  cut_baymax:     {motion: cutting, from: [-9.4, -3.0, 84.5], to: [-7.8, 4.5, 68.3], duration: 6.95, amplitude: [2.0, 2.0, 2.6]}
  glue_baymax:    {motion: gluing, from: [-4.4, -6.2, 78.7], to: [-9.5, -6.2, 76.7], pull: 0.8, duration: 4.85, amplitude: [1.15, 0.45, 0.85]}
  stick_baymax:   {motion: sticking, from: [-7.5, -5.0, 86.2], to: [-2.1, -6.6, 77.2], duration: 2.75, amplitude: [1.6, 1.6, 2.4]}
  write_birthday: {motion: writing, from: [-4.3, -6.5, 79.0], to: [-7.8, -6.4, 76.7], duration: 2.28, amplitude: [0.15, 0.02, 0.1]}
