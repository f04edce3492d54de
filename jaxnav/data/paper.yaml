# jaxnav default map (SPEC section 1): our reconstruction of the paper's Figure 7, which is not in
# the text. 25 m x 25 m at 0.1 m per cell, origin at the lower-left corner, open border.
# wall A x[10,20] y[19,19.5]; wall B x[19,19.5] y[5,14]; block C x[2,4] y[10,12]; block D x[10,12] y[2,4]
image: paper.pgm
resolution: 0.1
origin: [0.0, 0.0, 0.0]
negate: 0
occupied_thresh: 0.65
free_thresh: 0.196
