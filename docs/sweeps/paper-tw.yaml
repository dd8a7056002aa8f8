# The paper's vehicle at other thrust-to-weight ratios (rotor_max_rad_s = sqrt(T/W m g / (4 b))),
# the shipped gain files unchanged: how much the Table 2 ratio rests on the assumed rotor limits
# (docs/tuning.md, "The assumed vehicle"). 4.08 is the first paper vehicle's T/W.
notes: "paper vehicle, T/W 4.08-8.0, shipped gains"
vehicles:
  - {label: "T/W 4.08", base: paper, rotor_max_rad_s: 999.8}
  - {label: "T/W 5.0", base: paper, rotor_max_rad_s: 1106.8}
  - {label: "T/W 5.5", base: paper, rotor_max_rad_s: 1160.8}
  - {label: "T/W 6.0 (paper.yaml)", base: paper}
  - {label: "T/W 7.0", base: paper, rotor_max_rad_s: 1309.6}
  - {label: "T/W 8.0", base: paper, rotor_max_rad_s: 1400.0}
