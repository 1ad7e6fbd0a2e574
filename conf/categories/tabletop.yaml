# An example category set of your own (agpose.geometry.read_category_sets): a file of conf/categories/ is one,
# named by the file. Use it with data.category_set=tabletop data.num_categories=4, and map your BOP object ids to
# these names in the dataset's categories.yaml (objects: {1: mug, 2: bowl, ...}).
categories: [mug, bowl, bottle, box]   # in 0-based id order (results files number them from 1)
symmetric: [bowl, bottle]              # continuous about their model's y axis: training canonicalises the label's
                                       # rotation about y, and the metric's rotation error ignores it
# symmetry:                            # per category, any other symmetry (models_info.json must list it too):
#   box: [x180, y180]                  #   a discrete group: rotations (names as z90, or 3x3 matrices), closed
#                                      #   into their group; or `box: z`, continuous about the model's z axis
