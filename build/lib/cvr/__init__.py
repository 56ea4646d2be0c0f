"""cvr: compressed volume rendering of multivariate, time-varying simulation volumes.

After S. Jain, W. Griffin, A. Godil, J. W. Bullard, J. Terrill and A. Varshney,
"Compressed Volume Rendering using Deep Learning".
"""

__version__ = "0.1.0"
