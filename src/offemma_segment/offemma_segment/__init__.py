"""OFF-EMMA VP-Block: OFFSEG-style two-stage segmentation of the front camera image
into a colour-labelled visual prompt."""
