# Rollout workers: as many replicas as you like (`kubectl scale deployment maca-workers
# --replicas=N`); each registers with the learner Service over TLS with the run token and
# reconnects by itself when the learner restarts.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: maca-workers
  labels: {app: maca-worker}
spec:
  replicas: 4
  selector:
    matchLabels: {app: maca-worker}
  template:
    metadata:
      labels: {app: maca-worker}
    spec:
      containers:
        - name: worker
          image: maca-swarm:local
          imagePullPolicy: IfNotPresent
          command: ["rollout-worker"]
          env:
            - {name: MACA_LEARNER, value: "https://learner:50051"}
            - {name: MACA_TLS_CA, value: /run/secrets/maca_ca}
            - {name: MACA_TOKEN_FILE, value: /run/secrets/maca_token}
            - {name: MACA_ENVS, value: "8"}
            - {name: RUST_LOG, value: warn}
            - name: MACA_HOST
              valueFrom:
                fieldRef: {fieldPath: metadata.name}
          resources:
            requests: {cpu: "1", memory: 128Mi}
            limits: {memory: 512Mi}
          volumeMounts:
            - {name: secrets, mountPath: /run/secrets, readOnly: true}
      volumes:
        - name: secrets
          secret:
            secretName: maca-secrets
            items:
              - {key: token, path: maca_token}
              - {key: ca.pem, path: maca_ca}
