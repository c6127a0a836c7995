"""The MT-ASP Cogment actor service: the teachers, the student and the intern.

Run it with ``python -m mtasp.app.actors --port 9003 --model-registry grpc://127.0.0.1:9002``. One
implementation per actor class; the teacher implementation serves all N teacher models
(each trial's actor config names the model it follows).
"""
