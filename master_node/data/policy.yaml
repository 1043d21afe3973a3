# Dosing policy of the cell: the limits validation enforces before any motion.
# Every number states where it comes from.

hard_max:
  # The cell refuses an item above its hard maximum per dose (raw herbs: per packet).
  # Toxic medicines (有小毒, 有毒, 有大毒): the Pharmacopoeia's upper bound itself.
  toxic_multiple: 1.0
  # Other medicines: this multiple of the upper bound. Assumption: clinicians routinely go
  # above the usual range (the herb paper's own Yi Guan Jian gives 生地黃 7 mace = 21.9 g
  # against ChP 10-15 g); twice the upper bound still catches unit slips such as g for mace.
  other_multiple: 2.0

granules:
  # Concentrated granules are extracts: one gram stands for several grams of raw herb, so
  # raw-herb limits are divided by this ratio. Assumption: about 5 g of raw herb per gram of
  # granules, a typical label ratio of concentrated single-herb granules; products differ, so
  # a medicine's own `granule_ratio` in medicines.yaml takes precedence.
  ratio_default: 5.0
  # The Pharmacopoeia's range is per day; a granule prescription counts doses. Powder paper
  # §4 (discussion): "a 3-day, 9-dose prescription (3 doses per day)".
  doses_per_day: 3

limits:
  # Assumption: 20 days at 3 doses a day; more is almost certainly a typing error.
  max_doses: 60
  # Assumption: well above the largest classical formulas; bounds the work spent on
  # hostile input.
  max_items: 40
  # Below the powder cell's load cell resolution (powder paper §3: HX711, 0.01 g) an amount
  # cannot be weighed.
  min_amount_g: 0.01
  # Above the powder cell's load cell range (powder paper §3: reads up to 1 kg) an amount per
  # dose is absurd whatever the medicine.
  absurd_amount_g: 1000
  # Sum of all items in one dose (granules) or one packet (raw herbs).
  # Assumption: granules, ten times a usual 3 g dose; raw herbs, a decoction packet rarely
  # holds more than ~250 g.
  max_dose_total_g: {granules: 30, raw_herbs: 400}
  # Sum over the whole order. Assumption: granules, what the mixing bowl on the lift holds;
  # raw herbs, ten full drawers of herb_cell.yaml.
  max_order_total_g: {granules: 500, raw_herbs: 5000}

toxic:
  # A prescription with two or more medicines at or above this toxicity needs a pharmacist's
  # override (rule TOXIC_COMBINATION). Assumption: cell policy, not a Pharmacopoeia rule;
  # 有小毒 herbs such as 細辛 are combined routinely, so they do not count.
  combination_level: 有毒
  # A medicine at this toxicity needs a pharmacist's override (rule TOXIC_MAJOR).
  # Assumption: cell policy; 有大毒 medicines are controlled (醫療用毒性藥品) and belong in a
  # pharmacist's hands.
  override_level: 有大毒

units:
  # Grams in the jin (斤) that the traditional units are parts of (16 liang 兩, 160 qian 錢 or
  # mace, 1600 fen 分, 16000 li 厘): what the prescribers this pharmacy serves mean by them.
  # Herb paper Table 2 footnote: 1 mace = 3.125 g, the jin of 500 g in 16 liang. Elsewhere the
  # same words weigh more: Hong Kong 604.79 g (Weights and Measures Ordinance, Cap. 68: 1 catty
  # = 0.60478982 kg, so 1 tael = 37.80 g and 1 mace = 3.780 g), Taiwan 600 g (1 台兩 = 37.5 g).
  jin_g: 500

lots:
  # A prescription accepted from a container whose lot expires within this many days is told
  # so (a warning), so that the lot is replaced before it runs out of date; after its expiry
  # date nothing is dispensed from it (GSP: medicines past their expiry date are not dispensed).
  # Assumption: 30 days, about the time a gallipot's 500 g lasts at the example cell's use.
  expiry_warning_days: 30
