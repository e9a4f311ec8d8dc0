# Functional-area segmentation (area class + 20-bit code per point), category given as input;
# full and single-view clouds (mixed). ~2 min of training on an H100.
base: seg
name: seg_category
model: {category_input: true}
train: {time_budget_min: 2}
