"""A synthetic visual question answering task that pooled features cannot solve (``python -m examples.vqa``).

Each image is a variable number of regions, each with a colour and a shape; each question names one
shape, among filler words, and asks for the colour of the region that has it. A region's features are
the sum of its colour's and its shape's embeddings, so the mean of the regions mixes every colour with
every shape: only a model that picks the right region can answer. Both sides are padded, with garbage.
"""
