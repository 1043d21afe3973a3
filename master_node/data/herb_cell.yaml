# The example herb-claw cell: one drawer per herb of Yi Guan Jian, as in the herb paper's
# experiment (§3, Figure 9, Table 2).
#
# Assumptions:
#   capacity_g 500: a TCM cabinet drawer holds about half a kilogram of cut herb.
#   low_threshold_g 110: five packets of the largest Yi Guan Jian item
#     (herb paper Table 2: 7 mace = 21.9 g, x 5 packets = 109 g).
#   hsv: OpenCV convention (H 0-179, S and V 0-255), [lo, hi] boxes; the vision node uses the
#     first. Each herb's colour in its ChP 2020 description (性状), tuned on the cell camera's
#     images of the drawers (here the simulated camera's: sim_hardware/herbs.py); a real cell
#     tunes them again on its own camera and lighting.

cell: herb
form: raw_herbs
# One packet per dose on the turntable under the pan: a raw-herb prescription of more doses than
# it has holders is refused (assumption: eight holders, as the simulated cell's turntable).
packets: 8

drawers:
  - id: drawer_1
    medicine: MAIDONG        # 表面淡黄色或灰黄色: pale yellow
    tag: DR-1
    capacity_g: 500
    stock_g: 500
    low_threshold_g: 110
    lot: INITIAL-FILL
    hsv: [{lo: [10, 40, 120], hi: [35, 140, 255]}]

  - id: drawer_2
    medicine: BEISHASHEN     # 表面淡黄白色: yellowish white
    tag: DR-2
    capacity_g: 500
    stock_g: 500
    low_threshold_g: 110
    lot: INITIAL-FILL
    hsv: [{lo: [10, 30, 130], hi: [35, 120, 255]}]

  - id: drawer_3
    medicine: GOUQIZI        # 表面红色或暗红色: red, hue wraps around 0
    tag: DR-3
    capacity_g: 500
    stock_g: 500
    low_threshold_g: 110
    lot: INITIAL-FILL
    hsv: [{lo: [170, 120, 80], hi: [12, 255, 255]}]   # lo above hi: the range wraps past 179 to 0

  - id: drawer_4
    medicine: DANGGUI        # 切面黄白色或淡棕黄色, 外皮黄棕色: pale brownish yellow slices
    tag: DR-4
    capacity_g: 500
    stock_g: 500
    low_threshold_g: 110
    lot: INITIAL-FILL
    hsv: [{lo: [8, 35, 110], hi: [30, 150, 255]}]

  - id: drawer_5
    medicine: SHENGDIHUANG   # 表面棕黑色或棕灰色: black-brown, dark
    tag: DR-5
    capacity_g: 500
    stock_g: 500
    low_threshold_g: 110
    lot: INITIAL-FILL
    hsv: [{lo: [0, 60, 25], hi: [25, 220, 95]}]

  - id: drawer_6
    medicine: CHUANLIANZI    # 表面金黄色至棕黄色: golden to brownish yellow
    tag: DR-6
    capacity_g: 500
    stock_g: 500
    low_threshold_g: 110
    lot: INITIAL-FILL
    hsv: [{lo: [10, 110, 90], hi: [28, 255, 255]}]
