size: 10000                 # the paper's Table II
