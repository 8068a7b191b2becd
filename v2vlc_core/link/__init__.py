"""The V2V link's logic without ROS or Zenoh (``pipeline``): parameters, key and attachment
scheme, receive pipeline. Kept out of ``runtime`` so the link node does not import torch
(``runtime`` loads the model code); only the lossy modes import it, on start."""
