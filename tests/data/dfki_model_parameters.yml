# Identified parameters of DFKI's double pendulum, design C.1, model 1.0: a verbatim copy of
# data/system_identification/identified_parameters/design_C.1/model_1.0/model_parameters.yml
# of github.com/dfki-ric-underactuated-lab/double_pendulum, last changed in commit
# 252bfbec3f8e9ce2128055bc2daa5ed8b067be5d (read at 1e8544e67f3da72a51ee52fbbb278e131ce2a43f).
I1: 0.031887199591513114
I2: 0.05086984812807257
Ir: 6.287203962819607e-05
b1: 0.001
b2: 0.001
cf1: 0.16
cf2: 0.12
g: 9.81
gr: 6.0
l1: 0.2
l2: 0.3
m1: 0.5234602302310271
m2: 0.6255677234174437
r1: 0.2
r2: 0.25569305436052964
tl1: 10.0
tl2: 10.0
